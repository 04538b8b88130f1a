"""Convolutional pyramid model and fitting-error PSF against the end-to-end pyramid and analytic values.

Small system: 8 m pupil on 64 px, 17 x 17 actuators (d = 0.5 m = 4 pupil px), 40 KL modes, a
polychromatic pyramid at 0.9 and 1.6 um with 32 px per pupil image, 3 lambda/D at 0.9 um
(1.69 lambda/D at 1.6 um), double precision.
"""

from __future__ import annotations

import numpy as np
import pytest

from polypwfs.atmosphere.turbulence import r0_at_wavelength
from polypwfs.optical_gain.convolutional import (
    ConvolutionalPyramid,
    FittingErrorPSF,
    fitting_error_psd,
    optical_gain,
)
from polypwfs.optics.dm import DeformableMirror
from polypwfs.optics.modes import kl_basis
from polypwfs.optics.psf import LongExposurePSF, psf_from_psd, strehl_ratio
from polypwfs.optics.pupil import circular_pupil
from polypwfs.reconstruction.calibration import push_pull
from polypwfs.wfs.pyramid import Pyramid, PyramidSignal

D = 8.0
N = 64
N_ACT = 17
PITCH = D / (N_ACT - 1)
WAVELENGTHS = np.array([0.9e-6, 1.6e-6])
AMPLITUDE = 1e-9  # push-pull [m rms]


@pytest.fixture(scope="module")
def system():
    pupil = circular_pupil(N, D)
    dm = DeformableMirror(pupil, D, N_ACT)
    maps = kl_basis(dm, 0.15, 25.0, 40).maps()
    pyramid = Pyramid(pupil, WAVELENGTHS, n_pixels=32, modulation=3.0, precision="double")
    signal = PyramidSignal(pyramid, pyramid.reference_intensities)
    model = ConvolutionalPyramid(pyramid)
    measure = lambda opd: signal.compute(pyramid.intensities(opd))  # noqa: E731
    im_cal = push_pull(measure, maps, AMPLITUDE, batch=20)  # (n_wl, n_signal, n_mode)
    spectra = model.mode_spectra(maps)
    yield {
        "pupil": pupil, "maps": maps, "pyramid": pyramid, "measure": measure, "model": model,
        "im_cal": im_cal, "spectra": spectra,
    }
    pyramid.close()


# ------------------------------------------------------------------------ calibration model
def test_calibration_interaction_matrix_scale_matches_end_to_end(system):
    """Diffraction-limited model IM vs the engine's push-pull IM: same units, same layout."""
    model, maps = system["model"], system["maps"]
    im = model.interaction_matrices(model.diffraction_psf(), maps, system["spectra"])
    ref = system["im_cal"]
    assert im.shape == ref.shape
    ratio = np.linalg.norm(im, axis=1) / np.linalg.norm(ref, axis=1)  # (n_wl, n_mode)
    corr = np.sum(im * ref, axis=1) / np.linalg.norm(im, axis=1) / np.linalg.norm(ref, axis=1)
    # measured: Frobenius ratio 0.955 (0.9 um), 0.948 (1.6 um); per mode 0.87-1.04; column
    # correlation median 0.99, min 0.92
    frobenius = np.linalg.norm(im, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
    assert np.all(np.abs(frobenius - 1) < 0.06)
    assert np.all(np.abs(np.median(ratio, axis=1) - 1) < 0.065)
    assert np.all((ratio > 0.85) & (ratio < 1.1))
    assert np.all(np.median(corr, axis=1) > 0.97)
    assert np.all(corr > 0.9)


def test_bare_ring_of_diracs_overestimates(system):
    """physics_checks.md: without the PSF the ring over-estimates the response (25-46% there)."""
    model, maps = system["model"], system["maps"]
    bare = model.interaction_matrices(None, maps, system["spectra"])
    ratio = np.linalg.norm(bare, axis=(1, 2)) / np.linalg.norm(system["im_cal"], axis=(1, 2))
    assert np.all(ratio > 1.25)


def test_piston_gives_no_signal_and_tf_is_hermitian(system):
    model = system["model"]
    tf = model.transfer_functions(model.diffraction_psf())
    np.testing.assert_allclose(tf[..., ::-1, ::-1], np.conj(tf), atol=1e-12 * np.abs(tf).max())
    piston = np.ones((1, N, N))
    tilt = system["maps"][:1]
    s_piston = model.signals(tf, piston)
    s_tilt = model.signals(tf, tilt)
    # the pupil-edge term makes the model exact for a piston (the plain IR * (P phi) is not)
    assert np.abs(s_piston).max() < 1e-10 * np.abs(s_tilt).max()


def test_footprint_fraction_of_calibration_is_the_engines(system):
    model, pyramid = system["model"], system["pyramid"]
    i0 = pyramid.reference_intensities
    fp = pyramid.pupil_footprint()
    np.testing.assert_allclose(model.footprint_fraction, i0[:, fp].sum(-1) / i0.sum((-2, -1)), rtol=1e-12)
    np.testing.assert_allclose(model.footprint_fractions(model.diffraction_psf()), model.footprint_fraction, rtol=1e-12)


def test_optical_gain_definition():
    rng = np.random.default_rng(0)
    cal = rng.standard_normal((2, 50, 7))
    sky = cal * np.array([0.5, 0.9, 1.0, 0.2, 0.7, 0.3, 0.1]) + 0.0
    np.testing.assert_allclose(optical_gain(sky, cal), np.broadcast_to([0.5, 0.9, 1.0, 0.2, 0.7, 0.3, 0.1], (2, 7)))
    orth = np.zeros((50, 1))
    orth[0] = 1.0
    assert optical_gain(orth[::-1], orth)[0] == 0.0


def test_fast_gains_equal_signal_space_gains(system):
    """The adjoint form equals <IM_sky, IM_cal> / ||IM_cal||^2 of the model's own IMs, for a batch of PSFs."""
    model, maps, spectra = system["model"], system["maps"], system["spectra"]
    fitting = FittingErrorPSF(system["pupil"], D, PITCH, 25.0, "square")
    psf = fitting.psf(np.array([0.1, 0.2])[:, None], WAVELENGTHS[None, :], **model.psf_sampling)  # (2, 2, n_f, n_f)
    fast = model.optical_gains(psf, maps, spectra=spectra)
    direct = optical_gain(
        model.interaction_matrices(psf, maps, spectra), model.interaction_matrices(model.diffraction_psf(), maps, spectra)
    )
    assert fast.shape == (2, 2, maps.shape[0])
    np.testing.assert_allclose(fast, direct, rtol=1e-9, atol=1e-12)
    # smaller at the shorter wavelength and at the smaller r0
    assert np.all(fast[:, 0] < fast[:, 1]) and np.all(fast[0] < fast[1])


def test_reused_gain_functionals_give_the_gains_of_each_new_psf(system):
    """Calibration side computed once (PSFGains' cache) vs recomputed: the same gains, bit for bit,
    for two different sky PSFs in turn (nothing of the first PSF leaks into the second)."""
    model, maps, spectra = system["model"], system["maps"], system["spectra"]
    fitting = FittingErrorPSF(system["pupil"], D, PITCH, 25.0, "square")
    functionals = model.gain_functionals(maps, spectra=spectra)
    for r0 in (0.1, 0.3):
        psf = fitting.psf(np.array([r0])[:, None], WAVELENGTHS[None, :], **model.psf_sampling)[0]
        fresh = model.optical_gains(psf, maps, spectra=spectra)
        np.testing.assert_array_equal(model.optical_gains(psf, maps, functionals=functionals), fresh)
    with pytest.raises(ValueError, match="functionals: made for 2 wavelengths x 40 modes.*10 modes are given"):
        model.optical_gains(psf, maps[:10], functionals=functionals)  # made for other modes: refused
    assert model.gain_functionals_bytes(maps.shape[0]) == functionals.q_real.nbytes * 2 + functionals.norm.nbytes
    assert not np.allclose(model.optical_gains(
        fitting.psf(np.array([[0.1]]), WAVELENGTHS[None, :], **model.psf_sampling)[0], maps, functionals=functionals),
        fresh)


def test_gains_on_fitting_error_screens_match_end_to_end(system, fitting_error_screens):
    """End-to-end push-pull around 8 fitting-error screens vs the model with their long-exposure PSF.

    g_i from the screen-averaged IM (identical to averaging per-screen gains: g is linear in IM_sky).
    """
    model, maps, measure = system["model"], system["maps"], system["measure"]
    rng = np.random.default_rng(2024)
    screens = fitting_error_screens(8, N, D, PITCH, 0.14, rng)
    screens -= np.sum(screens * system["pupil"], axis=(1, 2), keepdims=True) / system["pupil"].sum()
    long_exposure = LongExposurePSF(system["pupil"], WAVELENGTHS, D, **model.psf_sampling)
    im_sky = np.zeros_like(system["im_cal"])
    flux = []
    for opd in screens:
        long_exposure.add(opd)
        im_sky += push_pull(lambda o: measure(o + opd), maps, AMPLITUDE, batch=20) / len(screens)
        frame = system["pyramid"].intensities(opd)
        flux.append(frame[:, model.footprint].sum(-1) / frame.sum((-2, -1)))
    psf = long_exposure.mean()
    g_e2e = optical_gain(im_sky, system["im_cal"])
    g_model = model.optical_gains(psf, maps, spectra=system["spectra"])
    # the footprint fraction on sky (more light far from the pyramid edges) is modelled
    np.testing.assert_allclose(model.footprint_fractions(psf), np.mean(flux, axis=0), rtol=5e-3)
    assert np.all(g_e2e < 0.95) and np.all(g_e2e[0] < g_e2e[1])  # a real optical-gain loss
    rel = g_model / g_e2e - 1
    above = model.mode_frequencies(system["spectra"])[None, :] > model.modulation_radii[:, None]
    assert above.sum() >= 40  # most modes lie above the modulation radius at both wavelengths
    # measured: above the modulation radius max 3.8% / rms 2.3% at 0.9 um, 1.5% / 0.8% at 1.6 um;
    # below it (tip/tilt, focus...) at most 4.2%
    assert np.abs(rel[above]).max() < 0.06
    assert np.sqrt(np.mean(rel[above] ** 2)) < 0.035
    assert np.abs(rel).max() < 0.08


# ------------------------------------------------------------------------ fitting-error PSF
@pytest.mark.parametrize("cutoff, k", [("square", 0.2313), ("circular", 0.2740)])
def test_fitting_variance_matches_k_d_over_r0(cutoff, k):
    """sigma^2 = k (d/r0)^(5/3) (Kolmogorov) within 2%; the grid (pixel d/8) holds ~97% of it."""
    n, diameter = 64, 8.0
    pitch = 8 * diameter / n  # pupil pixel = d/8
    fitting = FittingErrorPSF(circular_pupil(n, diameter), diameter, pitch, np.inf, cutoff)
    expected = k * (pitch / 0.1) ** (5 / 3)
    assert fitting.variance(0.1) == pytest.approx(expected, rel=0.02)
    assert 0.95 < fitting.grid_variance(0.1) / expected < 0.99
    # sum(W) df^2 of the PSD on the FFT grid of the pupil is the grid variance
    df = fitting.frequencies[1] - fitting.frequencies[0]
    w = fitting_error_psd(fitting.frequencies, 0.1, np.inf, pitch, cutoff=cutoff)
    assert np.sum(w) * df**2 == pytest.approx(fitting.grid_variance(0.1), rel=1e-10)


def test_fitting_psf_strehl_is_exp_minus_variance_and_equals_psf_from_psd():
    n, diameter, pitch, r0, wl = 64, 8.0, 1.0, 0.12, 1.65e-6
    pupil = circular_pupil(n, diameter)
    fitting = FittingErrorPSF(pupil, diameter, pitch, 25.0, "square")
    psf = fitting.psf(r0, wl, oversampling=2, n_lambda_over_d=40)
    sigma2 = fitting.variance(r0, wl)
    assert 0.2 < sigma2 < 1.5
    assert strehl_ratio(psf) == pytest.approx(np.exp(-sigma2), rel=0.01)
    # the variance scales with r0 as lambda^(6/5): sigma^2(r0, lambda) = sigma^2_500nm(r0(lambda))
    assert sigma2 == pytest.approx(fitting.variance(r0_at_wavelength(r0, wl)), rel=1e-12)
    # without the variance beyond the grid it is polypwfs.optics.psf.psf_from_psd of the PSD
    grid_only = FittingErrorPSF(pupil, diameter, pitch, 25.0, "square", include_beyond_grid=False)
    w = fitting_error_psd(grid_only.frequencies, r0, 25.0, pitch, wl, "square")
    reference = psf_from_psd(w, grid_only.frequencies, pupil, diameter, oversampling=2, n_lambda_over_d=40)
    np.testing.assert_allclose(grid_only.psf(r0, wl, 2, 40), reference, rtol=0, atol=1e-10)
    assert strehl_ratio(psf) < strehl_ratio(reference)


def test_bad_psf_shape_is_rejected(system):
    with pytest.raises(ValueError, match="psf: expected"):
        system["model"].transfer_functions(np.ones((10, 10)))
