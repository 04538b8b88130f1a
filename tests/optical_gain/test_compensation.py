"""OG tracking and compensation in the closed loop (issue 8; paper Secs. 4.3-4.5, 5.5, 5.6).

The demo system with 60 modes (4 m, 20 cm pitch, Z Y J H, r0 = 8 cm, 500 Hz): ``run(system)``
attaches the compensator from the configuration, writes its updates to the telemetry, computes
``og_true`` from the closed-loop PSF, and never runs away (clamp/hold).
"""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from polypwfs.config import load_preset
from polypwfs.optical_gain.compensation import STATUSES, lut_gains_at
from polypwfs.optical_gain.tracking import fit_r0
from polypwfs.optics.modes import radial_order_of_mode
from polypwfs.simulation.loop import build, run

R0 = 0.08  # the demo preset's r0 [m]

BASE = {
    "source.magnitude": None,  # noise-free (the demo preset has photon noise through the MKID)
    "detector.kind": "ideal",
    "dm.n_modes": 60,
    "run.duration": "0.8 s",
    "run.settle_time": "0.1 s",
    "optical_gain.window": "0.2 s",
    "optical_gain.update_period": "0.1 s",
    "optical_gain.truth_frames": 200,
}


@pytest.fixture(scope="module")
def noise_free(tmp_path_factory):
    cfg = load_preset("demo").updated(**BASE)
    system = build(cfg)
    lut = system.optical_gain_lut(tmp_path_factory.mktemp("lut"))
    return system, lut


@pytest.fixture(scope="module")
def compensated(noise_free):
    system, _ = noise_free
    system.reset(**{"optical_gain.compensation": True})
    return run(system)


def test_run_honours_the_configuration_and_records_the_updates(compensated):
    """Item 0: run(system) with optical_gain.tracking/compensation attaches the compensator; its
    updates are telemetry variables with units and long names."""
    ds = compensated.telemetry
    n_up = 8  # 0.8 s / 0.1 s
    assert ds.sizes["og_time"] == n_up
    np.testing.assert_allclose(ds["og_time"].values, np.arange(1, n_up + 1) * 0.1)
    for name, dims in {
        "r0_fit": ("og_time",), "ratio_tracked": ("og_time", "band", "mode"), "optical_gains": ("og_time", "band", "mode"),
        "weights": ("og_time", "band", "mode"), "loop_gains": ("og_time", "mode"), "og_status": ("og_time",),
        "og_true": ("band", "mode"), "ratio_true": ("band", "mode"), "noise_variance": ("band", "mode"),
    }.items():
        assert ds[name].dims == dims, name
        assert ds[name].attrs["long_name"], name
        assert name == "og_status" or "units" in ds[name].attrs
    assert set(ds["og_status"].values) <= set(STATUSES)
    assert "ok" in set(ds["og_status"].values)
    # compensation applied the estimate of the previous update to the last frame (the update at
    # the last frame comes after its reconstruction): c_poly = mean_b c_b / g_b (equal weights)
    g = ds["optical_gains"].values[-2]
    c = ds["c_band"].values[-1]
    np.testing.assert_allclose(ds["c_poly"].values[-1], (c / g).mean(axis=0), rtol=1e-4, atol=1e-13)
    # noise-free: no photon counts recorded, zero noise variance
    assert "photons" not in ds and ds.attrs["photon_noise"] == 0
    assert not np.any(ds["noise_variance"].values)
    # the tracker ends near the true r0 (paper H7; the demo's 15%)
    assert compensated.summary["r0_tracked_m"] == pytest.approx(R0, rel=0.15)


def test_og_true_from_the_psf_agrees_with_the_lut(noise_free, compensated):
    """Item 1: the convolutional model on the closed-loop PSF (og_true) against the LUT (the same
    model on a fitting-error PSF). At the r0 that best explains the true ratios the gains agree
    within 10%; the loop's PSF also holds servo-lag and aliasing, so og_true is lower than the
    LUT at the true r0 (measured 4%, docs/optical-gain-tracking.md)."""
    _, lut = noise_free
    ds = compensated.telemetry
    g_true, ratio_true = ds["og_true"].values, ds["ratio_true"].values
    np.testing.assert_allclose(ratio_true, g_true / g_true[-1:], rtol=1e-12)
    orders = radial_order_of_mode(np.arange(g_true.shape[1]))
    per_order = np.array([[ratio_true[b, orders == n].mean() for n in np.unique(orders)] for b in range(4)])
    fit = fit_r0(per_order, lut["optical_gain"])
    g_lut = lut_gains_at(lut["optical_gain"], fit.r0)
    np.testing.assert_allclose(g_true.mean(axis=1), g_lut.mean(axis=1), rtol=0.10)
    assert np.median(np.abs(g_true / g_lut - 1)) < 0.10
    # gains fall towards the short wavelengths (paper Fig. OG): Z < Y < J < H
    assert np.all(np.diff(g_true.mean(axis=1)) > 0)
    at_true = lut_gains_at(lut["optical_gain"], R0).mean(axis=1)
    assert np.all(g_true.mean(axis=1) < at_true)


@pytest.mark.parametrize("source", ["psf", "lut"])
def test_sources_are_interchangeable(noise_free, compensated, source):
    """Item 1: optical_gain.source psf (refreshed each update from the PSF of the frames before
    it) or lut (the LUT at the configured r0) compensate as well as the tracker."""
    system, lut = noise_free
    system.reset(**{"optical_gain.compensation": True, "optical_gain.source": source})
    result = run(system)
    ds = result.telemetry
    g = ds["optical_gains"].values
    assert ds["optical_gains"].attrs["source"] == source
    if source == "lut":
        np.testing.assert_allclose(g[-1], np.clip(lut_gains_at(lut["optical_gain"], R0), 0.1, 1.5))
    else:  # refreshed every update, about og_true
        assert not np.allclose(g[-1], g[-2])
        np.testing.assert_allclose(g[-1].mean(axis=1), ds["og_true"].values.mean(axis=1), rtol=0.05)
    assert result.summary["strehl_k"] == pytest.approx(compensated.summary["strehl_k"], abs=0.03)


def test_hold_and_clamp(noise_free, compensated):
    """Item 5: a fit whose residual is too large is held (the gains stay at the last good ones,
    here the calibration state: the run equals one without compensation); gains below the
    clamp range are clipped and marked."""
    system, _ = noise_free
    system.reset(**{"optical_gain.compensation": False, "optical_gain.source": "tracker"})
    plain = run(system)
    system.reset(**{"optical_gain.compensation": True, "optical_gain.max_fit_residual": 1e-6})
    held = run(system)
    assert set(held.telemetry["og_status"].values) <= {"held", "no-data"}
    np.testing.assert_array_equal(held.telemetry["c_poly"].values, plain.telemetry["c_poly"].values)
    system.reset(**{"optical_gain.compensation": True, "optical_gain.max_fit_residual": 0.3, "optical_gain.gain_min": 0.95})
    clamped = run(system)
    status = clamped.telemetry["og_status"].values
    assert "clamped" in set(status)
    g = clamped.telemetry["optical_gains"].values[status == "clamped"]
    assert g.min() >= 0.95 and np.isclose(g.min(), 0.95)


def test_compensation_stays_stable_on_a_coarse_10m_system(tmp_path):
    """Item 5: the 10 m / 0.5 m-pitch system (21 x 21 actuators, 12.5 cm pupil pixels) on which
    compensation once diverged: with the clamp and the hold it stays stable and is no worse than
    the uncompensated loop (K-band Strehl within 0.01 or better)."""
    cfg = load_preset("demo").updated(**{
        **BASE, "telescope.diameter": "10 m", "optical_gain.truth_frames": 0,
    })
    system = build(cfg)
    system.optical_gain_lut(tmp_path)
    out = {}
    for comp in (False, True):
        system.reset(**{"optical_gain.compensation": comp})
        out[comp] = run(system)
    plain, comp = out[False].summary, out[True].summary
    assert comp["strehl_k"] >= plain["strehl_k"] - 0.01, (plain["strehl_k"], comp["strehl_k"], comp["og_status"])
    rms = out[True].telemetry["residual_rms_nm"].values
    assert np.all(np.isfinite(rms))
    assert rms[-100:].mean() < 1.2 * rms[100:200].mean()  # no growth once closed
    g = out[True].telemetry["optical_gains"].values
    assert g.min() >= cfg.optical_gain.gain_min and g.max() <= cfg.optical_gain.gain_max


def _limiting_magnitude_ci_case(**changes):
    """The ci system of the limiting_magnitude study (its spec's ``set``), one of its cases."""
    import yaml

    text = (resources.files("polypwfs.studies") / "specs" / "limiting_magnitude.ci.yaml").read_text()
    spec = yaml.safe_load(text)
    return load_preset(spec["base"]).updated(**{**spec["set"], **changes})


@pytest.mark.slow
def test_psf_compensation_cannot_run_away_at_a_faint_magnitude():
    """Item 5 on the limiting_magnitude ci system: the single-band H sensor at H = 13.5,
    compensated through the closed-loop PSF with step iv, used to run away (30 um residual,
    docs/studies.md) as the PSF-derived gains fell (0.62, 0.53, 0.39, then the clamp) and their
    boost fed the noise back. The guard (``optical_gain.max_gain_drop``) detects the fall and
    returns to the uncompensated loop: it stays locked (well below 1.1 um, half the K-band
    wavelength) and within 10% (rms) of the same case uncompensated at the fixed gain 0.4."""
    case = {"atmosphere.r0": "8 cm", "source.magnitude": 13.5, "pyramid.bands": ["H"],
            "optical_gain.source": "psf", "optical_gain.tracking": False}
    system = build(_limiting_magnitude_ci_case(**case))
    out = {}
    for comp in (True, False):
        system.reset(**{"optical_gain.compensation": comp})
        out[comp] = run(system)
    comp, plain = out[True], out[False]
    status = comp.telemetry["og_status"]
    assert "lost_lock_time" in status.attrs and status.values[-1] == "held", status.values
    assert np.all(comp.telemetry["optical_gains"].values[-1] == 1.0)  # the uncompensated state
    rms = comp.telemetry["residual_rms_nm"].values[comp.summary["settle_frames"]:]  # the loop closes from open
    assert np.all(np.isfinite(rms)) and rms.max() < 1100.0, rms.max()
    assert comp.summary["residual_rms_nm"] <= 1.10 * plain.summary["residual_rms_nm"], (
        comp.summary["residual_rms_nm"], plain.summary["residual_rms_nm"])
