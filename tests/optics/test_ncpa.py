"""Chromatic NCPA: model, and the over-application of PWFS offsets by 1/OG (issue #10.5)."""

import numpy as np
import pytest

from polypwfs.studies import IDEAL_NOISE_FREE

from polypwfs.atmosphere.screens import Atmosphere
from polypwfs.config import load_preset
from polypwfs.optics.ncpa import (
    ChromaticNCPA,
    cauchy_chromatic_factor,
    chromatic_ncpa_estimate,
    sensor_path_signals,
    static_loop_null,
)
from polypwfs.simulation.loop import build
from polypwfs.studies.ncpa import sky_optical_gains


def test_chromatic_model():
    wl = np.array([0.9e-6, 1.25e-6, 1.6e-6])
    k = cauchy_chromatic_factor(wl, 1.25e-6)
    assert k[1] == 0 and k[0] > 0 > k[2]
    m = ChromaticNCPA(np.array([1e-8, 0.0]), np.array([0.0, 2e-8]), 1.25e-6)
    c = m.coefficients(wl)
    assert np.allclose(c[:, 0], 1e-8) and np.allclose(c[:, 1], 2e-8 * k)
    with pytest.raises(ValueError, match="ncpa"):
        ChromaticNCPA(np.zeros(3), np.zeros(2), 1e-6)


def test_chromatic_estimate_removes_the_common_part():
    w = np.full((3, 2), 1 / 3)
    g = np.array([[0.5, 0.6], [0.6, 0.7], [0.8, 0.9]])
    delta = np.array([[1.0, -2.0], [0.0, 1.0], [2.0, 4.0]])
    x = np.array([5.0, 7.0])  # any achromatic DM state
    est = chromatic_ncpa_estimate(g * (x + delta), w, g)
    assert np.allclose(est, delta - delta.mean(axis=0))


@pytest.fixture(scope="module")
def one_band():
    # demo optics, one band (J), 40 modes; fitting-error screens: the atmosphere minus its
    # projection on the controlled modes
    cfg = load_preset("demo").updated(**{
        **IDEAL_NOISE_FREE, "pyramid.bands": ["J"], "dm.n_modes": 40,
        "optical_gain.tracking": False, "optical_gain.compensation": False,  # one band: no ratios
    })
    system = build(cfg)
    atm = Atmosphere.from_config(cfg.atmosphere, cfg.telescope, np.random.default_rng(2))
    screens = []
    for _ in range(2):
        atm.advance(0.5)
        opd = atm.opd().astype(float)
        opd -= np.tensordot(system.basis.project(opd), system.basis.maps(), axes=(0, 0))
        screens.append(opd * system.pupil)
    screens = np.array(screens)
    return system, np.concatenate([screens, -screens]).astype(np.float32)


def test_offsets_are_over_applied_by_one_over_og(one_band):
    system, screens = one_band
    g = sky_optical_gains(system, screens)  # (1, n_mode), independent push-pull measurement
    assert 0.3 < g.mean() < 0.95
    n_mode = system.n_modes
    modes = np.arange(4, 10)
    delta = np.zeros(n_mode)
    delta[modes] = 15e-9
    ncpa = ChromaticNCPA(delta, np.zeros(n_mode), 1.25e-6)
    maps = system.basis.maps().astype(np.float32)
    static = ncpa.opd(maps, system.sensor.sampling.wavelengths).astype(np.float32)
    recon = system.reconstructor.astype(float)

    def c_of(st):
        def c(x):
            dm = np.tensordot(x.astype(np.float32), maps, axes=(0, 0))
            return np.einsum("bms,nbs->nbm", recon, sensor_path_signals(system.sensor, screens + dm, st)).mean(0)
        return c

    w, ones = np.ones((1, n_mode)), np.ones((1, n_mode))
    offsets = np.einsum("bms,bs->bm", recon, sensor_path_signals(system.sensor, np.zeros(maps.shape[1:], np.float32), static))
    x0, _, _ = static_loop_null(c_of(None), 0 * offsets, w, ones, n_mode=n_mode, loop_gain=0.7)
    x_none, _, _ = static_loop_null(c_of(static), 0 * offsets, w, ones, n_mode=n_mode, loop_gain=0.7)
    x_raw, _, _ = static_loop_null(c_of(static), offsets, w, ones, n_mode=n_mode, loop_gain=0.7)
    x_og, _, _ = static_loop_null(c_of(static), g * offsets, w, ones, n_mode=n_mode, loop_gain=0.7)
    applied = (x_raw - x_none)[modes]
    needed = (x0 - x_none)[modes]
    assert np.allclose(needed, delta[modes], rtol=0.1)  # without offsets the loop flattens the WFS path
    ratio = applied / needed
    # paper Sec. 7.5: over-applied; linear theory (polypwfs.optics.ncpa): by 1/g. Tolerance 20%
    # per mode (mode cross-talk of the on-sky response with 4 screens), 10% on the mean.
    assert np.all(ratio > 1.1)
    assert np.allclose(ratio, 1 / g[0, modes], rtol=0.2)
    assert ratio.mean() == pytest.approx(np.mean(1 / g[0, modes]), rel=0.1)
    # offsets scaled by the optical gains remove most of the science-path error
    err_raw = np.linalg.norm(x_raw - x0)
    assert np.linalg.norm(x_og - x0) < 0.35 * err_raw


def test_static_opd_is_added_at_each_wavelength():
    from polypwfs.optics.pupil import circular_pupil
    from polypwfs.wfs.pyramid import Pyramid

    wl = np.array([0.9e-6, 1.6e-6])
    pyr = Pyramid(circular_pupil(32, 4.0), wl, n_pixels=8, modulation=2.0, precision="double", n_threads=1)
    rng = np.random.default_rng(0)
    opd = 50e-9 * rng.standard_normal((32, 32))
    static = 40e-9 * rng.standard_normal((2, 32, 32))
    got = pyr.intensities(opd, static)
    # reference: the whole sensor driven with (opd + static_lambda), keeping wavelength lambda
    full = pyr.intensities(opd[None] + static)  # (2 OPDs, 2 wavelengths, ny, nx)
    assert np.allclose(got, full[[0, 1], [0, 1]], rtol=1e-9, atol=1e-15)
    assert not np.allclose(got[0], full[1, 0])  # the two static OPDs differ
