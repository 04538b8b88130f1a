"""Wide and merged colour bands sampled in wavelength (issue 8, item 6).

A merged band (case 3's Z+Y) or a band wider than 15% of its centre (H: 290 nm at 1644 nm,
17.6%) is simulated at 3 wavelengths weighted by the star's photons and the detector's band
response; the look-up table and the closed-loop PSF model average their gains with the same
weights; and that average agrees with the end-to-end sensor's optical gain for a merged band
as for a single one.
"""

from __future__ import annotations

import numpy as np
import pytest

from polypwfs.config import validate_config
from polypwfs.optical_gain.convolutional import optical_gain
from polypwfs.optical_gain.lut import PSFGains, band_sampling
from polypwfs.reconstruction.calibration import push_pull
from polypwfs.simulation.loop import build
from polypwfs.spectral.bands import resolve_bands
from polypwfs.wfs.sensor import spectral_sampling


def test_case_3_no_longer_sits_in_the_absorption_gap():
    bands = resolve_bands((), colour_case=3)
    zy = bands[0]
    assert zy.name == "Z+Y"
    # the band's single representative wavelength (the former sampling) lies in the Z-Y gap
    assert zy.centre_m == pytest.approx(958e-9, abs=1e-9) and 925e-9 < zy.centre_m < 970e-9
    s = spectral_sampling(bands, None, "G2V")
    wl, w = s.wavelengths[s.band_index == 0], s.weights[s.band_index == 0]
    assert wl.size >= 3
    assert not np.any(np.isclose(wl, zy.centre_m, atol=1e-9))
    # every sample collects light: inside Z (830-925 nm) or Y (970-1070 nm), none in the gap
    assert np.all(((wl > 830e-9) & (wl < 925e-9)) | ((wl > 970e-9) & (wl < 1070e-9)))
    assert ((wl < 925e-9).any() and (wl > 970e-9).any())
    np.testing.assert_allclose(w.sum(), 1.0)
    # G2V photons per unit wavelength rise towards the red (n_ph ~ lambda F_lambda): the
    # weights are not flat
    assert not np.allclose(w, 1 / 3, rtol=0.01)


def test_default_sampling_per_band():
    s = spectral_sampling(resolve_bands(("Z", "Y", "J", "H")), None, "G2V")
    # Z 10.8%, Y 9.7%, J 12.8% of their centres: one wavelength; H 17.6%: three
    assert np.bincount(s.band_index).tolist() == [1, 1, 1, 3]
    assert spectral_sampling(resolve_bands(("H",)), 1, "G2V").wavelengths.size == 1  # explicit count wins


@pytest.fixture(scope="module")
def merged_system():
    cfg = validate_config({
        "telescope": {"diameter": "8 m", "resolution": 64},
        "pyramid": {"bands": ["Z+Y", "H"], "n_pixels": 32, "modulation": 3.0, "precision": "double"},
        "dm": {"n_actuators": 17, "n_modes": 30},
        "source": {"spectral_type": "G2V"},
    })
    return build(cfg)


def test_lut_and_end_to_end_sensor_agree_for_merged_and_single_bands(merged_system, fitting_error_screens):
    """End-to-end push-pull of the sensor (3 wavelengths in Z+Y, 3 in H, counted per band)
    around 4 fitting-error screens, against the convolutional model on their long-exposure PSF
    averaged with the LUT's band weights. The model-vs-end-to-end accuracy of a single
    wavelength is 2-4% rms (tests/optical_gain/test_convolutional.py); a band must do as well."""
    system = merged_system
    model = PSFGains.from_system(system)
    _, average = band_sampling(system.config)
    np.testing.assert_allclose(model.band_matrix, average, rtol=1e-10)  # the LUT's sampling and weights
    sensor, pupil = system.sensor, system.pupil
    screens = fitting_error_screens(4, 64, 8.0, 0.5, 0.14, np.random.default_rng(8))
    screens -= np.sum(screens * pupil, axis=(1, 2), keepdims=True) / pupil.sum()
    maps = system.basis.maps().astype(float)
    amp = system.config.control.calibration_amplitude
    acc = model.accumulator()
    im_sky = np.zeros_like(system.interaction.matrix)
    for opd in screens:
        acc.add(opd)
        im_sky += push_pull(lambda o, opd=opd: sensor.expected_signals(o + opd), maps, amp, batch=15) / len(screens)
    g_e2e = optical_gain(im_sky, system.interaction.matrix)  # (band, mode)
    g_model = model.gains(acc.mean())
    assert np.all(g_e2e < 0.95) and g_e2e[0].mean() < g_e2e[1].mean()  # a real OG loss, larger at short wavelengths
    rel = g_model / g_e2e - 1
    rms = np.sqrt(np.mean(rel**2, axis=1))
    assert np.all(rms < 0.04), rms
    # the merged band agrees as well as the single one
    assert rms[0] < rms[1] + 0.02, rms
