"""ADC feedback: the chromatic tilt seen by the sensor, and the slow loop converging / diverging."""

import numpy as np
import pytest

from polypwfs.control.adc_feedback import chromatic_tilt, mode_tilts
from polypwfs.simulation.loop import build
from polypwfs.studies.adc_feedback import feedback_run, study_config


def test_mode_tilts_recover_the_gradient_of_a_plane():
    n, scale = 20, 0.1
    iy, ix = np.mgrid[:n, :n]
    idx = np.flatnonzero(np.hypot(ix - 9.5, iy - 9.5) < 9)
    x, y = (ix.ravel()[idx] - 9.5) * scale, (iy.ravel()[idx] - 9.5) * scale
    modes = np.stack([2e-7 * x - 5e-8 * y + 3e-9, np.cos(x) * 0 + 1.0], axis=1)  # a plane, a piston
    t = mode_tilts(modes, idx, n, scale)
    assert t[0] == pytest.approx([2e-7, -5e-8], rel=1e-9)
    assert np.allclose(t[1], 0.0, atol=1e-15)
    c = np.array([[1.0, 0.0], [3.0, 0.0]])  # two bands
    assert np.allclose(chromatic_tilt(c, t), [[-2e-7, 5e-8], [2e-7, -5e-8]])


@pytest.fixture(scope="module")
def noise_free():
    return study_config("ci", **{"source.magnitude": None, "run.duration": 0.3})


def test_sensor_sees_the_model_chromatic_tilt(noise_free):
    system = build(noise_free)
    disp, sampling = system.dispersion, system.sensor.sampling
    basis = system.basis
    tilts = mode_tilts(basis.modes, basis.pupil_indices, basis.resolution, noise_free.telescope.pixel_scale, basis.weights)
    s = system.sensor.expected_signals(np.zeros(system.pupil.shape, np.float32))
    measured = chromatic_tilt(np.einsum("bms,bs->bm", system.reconstructor, s), tilts)  # (n_band, 2)
    model = disp.chromatic_residual(sampling.wavelengths)  # one wavelength per band, equal weights
    # the ADC set for 30 deg at 45 deg: +-2-3 lambda_Z/D along the elevation axis (+y);
    # measured with the sign of the model and a gain near 1: above 1 because a modulated pyramid's
    # tilt signal grows like arcsin(a / r_mod) (Verinaud 2004), steeper at a ~ r_mod than at 0
    gain = np.sum(measured * model) / np.sum(model * model)
    assert 0.7 < gain < 1.4
    assert np.max(np.abs(measured - gain * model)) < 0.15 * np.max(np.abs(model))


def test_feedback_converges_and_diverges_with_the_sign_flipped(noise_free):
    _, good = feedback_run(noise_free, gain=0.5, period_s=0.02, n_frames=150)
    _, bad = feedback_run(noise_free, gain=-0.5, period_s=0.02, n_frames=60)
    # start: ADC set for 30 deg at 45 deg, ~4.5 lambda_Z/D peak-to-valley over Z..H (the
    # analytic (1 - tan 30 / tan 45) of the 800-1800 nm dispersion, sampled at the band centres)
    assert good["chromatic_tilt_before_lambda_z_over_d"] > 3.0
    # converged to the turbulence-limited estimate of this tiny noise-free system (10 frames per
    # update: per-band optical-gain differences of the residual tilt leak in at ~0.2 lambda_Z/D)
    assert good["chromatic_tilt_after_lambda_z_over_d"] < 0.06 * good["chromatic_tilt_before_lambda_z_over_d"]
    assert good["rotation_end_deg"] == pytest.approx(good["rotation_correct_deg"], abs=1.0)
    assert bad["chromatic_tilt_after_lambda_z_over_d"] > 1.5 * bad["chromatic_tilt_before_lambda_z_over_d"]


def test_reset_changes_the_zenith_angle_without_a_rebuild(noise_free):
    system = build(noise_free)
    before = system.sensor.pyramid.psf_offsets.copy()
    system.reset(**{"adc.set_zenith_angle": 45.0})  # now set for the true zenith angle
    after = system.sensor.pyramid.psf_offsets
    # the chromatic offsets shrink from ~100 mas p-v to the ADC's < 1 mas design residual
    assert np.ptp(after[:, 1] * system.sensor.pyramid.wavelengths) < 0.02 * np.ptp(before[:, 1] * system.sensor.pyramid.wavelengths)
    system.reset(**{"adc.enabled": False})
    assert np.all(system.sensor.pyramid.psf_offsets == 0) and system.dispersion is None
