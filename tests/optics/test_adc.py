"""ADC residual dispersion: correct setting, wrong zenith angle and rotation error against the
analytic residuals, and the sky-model part against atmosphere.dispersion."""

import numpy as np
import pytest

from polypwfs.atmosphere.dispersion import adc_residual, band_dispersion
from polypwfs.optics.adc import ADC, MAS, Air, AtmosphericDispersion, atmospheric_dispersion

LAM = np.linspace(800e-9, 1800e-9, 201)
Z45 = np.radians(45.0)


@pytest.fixture(scope="module")
def adc():
    return ADC.design()


def test_dispersion_model_is_the_paper_check_value():
    # atmosphere/dispersion.py docstring: Smith, Maunakea, 640-1650 nm at 45 deg = 0.419"
    pv = np.ptp(atmospheric_dispersion(np.array([640e-9, 1650e-9]), 1.2e-6, Z45))
    assert pv / MAS == pytest.approx(419.0, abs=0.5)
    assert pv == pytest.approx(band_dispersion(640e-9, 1650e-9, Z45))


def test_correct_adc_leaves_under_1_mas_at_45_deg(adc):
    # issue #10: "an ADC at the right angle leaves less than 1 mas of residual over the band at 45 deg"
    phi = adc.rotation_for(Z45)
    r = adc.residual(LAM, Z45, phi)
    assert np.ptp(r[:, 0]) / MAS < 1.0
    assert np.allclose(r[:, 1], 0.0)
    # and it removes > 99.5% of the 251 mas of uncorrected dispersion
    assert np.ptp(atmospheric_dispersion(LAM, adc.reference_wavelength, Z45)) / MAS > 250.0


def test_adc_set_for_wrong_zenith_leaves_the_analytic_residual(adc):
    # matched ADC: A(phi_set) ~ Delta R(z_set) = Delta R(z) tan z_set / tan z, so the residual is
    # (1 - tan z_set / tan z) Delta R(z) (module docstring of optics/adc.py)
    z_set = np.radians(30.0)
    r = adc.residual(LAM, Z45, adc.rotation_for(z_set))[:, 0]
    expected = (1 - np.tan(z_set) / np.tan(Z45)) * atmospheric_dispersion(LAM, adc.reference_wavelength, Z45)
    assert np.ptp(expected) / MAS == pytest.approx(106.2, abs=0.5)  # (1 - tan30) * 251.26 mas
    assert np.max(np.abs(r - expected)) / MAS < 1.0


def test_rotation_error_leaves_the_analytic_residual(adc):
    phi = adc.rotation_for(Z45)
    eps = np.radians(1.0)
    r = adc.residual(LAM, Z45, phi + eps)[:, 0]
    expected = (1 - np.cos(phi + eps) / np.cos(phi)) * atmospheric_dispersion(LAM, adc.reference_wavelength, Z45)
    assert np.max(np.abs(r - expected)) / MAS < 1.0
    # first order: 2 sin(phi) delta(lambda) eps, the rotation response
    assert np.allclose(adc.rotation_response(LAM, phi) * eps, r - adc.residual(LAM, Z45, phi)[:, 0], atol=0.05 * MAS)


def test_sky_model_error_equals_the_dispersion_module_adc_residual(adc):
    # the part of the residual due to the sky following Ciddor while the ADC is set from Smith is
    # exactly atmosphere.dispersion.adc_residual (independent implementation of the same difference)
    phi = adc.rotation_for(Z45)
    sky = Air(model="ciddor")
    r_wet = adc.residual(LAM, Z45, phi, sky)[:, 0]
    r_dry = adc.residual(LAM, Z45, phi)[:, 0]
    ref = adc_residual(LAM, adc.reference_wavelength, Z45, adc_model="smith", sky_model="ciddor")
    assert np.allclose(r_wet - r_dry, ref, atol=1e-13)


def test_orientation_error_puts_the_dispersion_across(adc):
    phi = adc.rotation_for(Z45)
    psi = np.radians(10.0)
    r = adc.residual(LAM, Z45, phi, orientation_error=psi)
    a = adc.dispersion(LAM, phi)
    assert np.allclose(r[:, 1], -np.sin(psi) * a)


def test_design_with_magnified_beam_gives_the_same_sky_residual():
    # prisms in a beam magnified 50x: apex angles ~50x larger (exact ray trace), same sky residual
    a1, a50 = ADC.design(), ADC.design(magnification=50.0)
    assert abs(a50.apex_angles[0] / a1.apex_angles[0]) == pytest.approx(50.0, rel=0.02)
    r1 = a1.residual(LAM, Z45, a1.rotation_for(Z45))[:, 0]
    r50 = a50.residual(LAM, Z45, a50.rotation_for(Z45))[:, 0]
    assert np.max(np.abs(r1 - r50)) / MAS < 0.05


def test_dispersion_component_rotates_onto_the_detector(adc):
    d = AtmosphericDispersion(adc, Z45, adc.rotation_for(np.radians(30.0)), parallactic_angle=0.0)
    r = d.residual(LAM)
    assert np.allclose(r[:, 1], 0.0) and np.ptp(r[:, 0]) / MAS > 100
    chrom = d.chromatic_residual(LAM)
    assert np.allclose(chrom.mean(axis=0), 0.0, atol=1e-15)
