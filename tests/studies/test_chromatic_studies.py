"""Chromatic-optics studies at CI size: the physics each one is meant to show."""

import json

import numpy as np
import pytest
import xarray as xr

from polypwfs.studies import get_study
from polypwfs.studies.flattened_pyramid import linear_range
from polypwfs.studies.pupil_dispersion import double_pyramid_apex, registration_part, superresolution_part


def test_adc_residual_study_writes_its_outputs(tmp_path):
    head = get_study("adc_residual")(tmp_path, size="ci")
    on_disk = json.loads((tmp_path / "headline.json").read_text())
    assert on_disk == pytest.approx(head)
    assert (tmp_path / "figure.png").stat().st_size > 1000
    ds = xr.open_dataset(tmp_path / "results.nc", engine="h5netcdf")
    # correct ADC: < 1 mas at 45 deg (issue #10); a 1 deg rotation error at 45 deg leaves
    # (1 - cos(phi + 1 deg) / cos(phi)) * 251.3 mas = 6.1 mas for phi = 54.7 deg (tan 45 / tan 60)
    assert head["correct_pv_mas_at_45deg"] < 1.0
    phi = np.arccos(np.tan(np.radians(45)) / np.tan(np.radians(60)))
    expected = (1 - np.cos(phi + np.radians(1)) / np.cos(phi)) * head["uncorrected_pv_mas_at_45deg"]
    assert head["rotation_error_1deg_pv_mas_at_45deg"] == pytest.approx(expected, abs=1.0)
    assert float(ds.pv_mas.sel(case="correct", zenith=0.0)) < 1e-3


def test_linear_range_of_an_analytic_response():
    a = np.linspace(0, 100, 11)
    est = a * (1 - (a / 100) ** 2)  # falls 20% below the truth at a = 44.7
    assert linear_range(a, est) == 40.0
    assert linear_range(a, a) == 100.0


def test_double_pyramid_apex_minimises_the_spread():
    r = double_pyramid_apex("CaF2", "N-F2", 0.1) / 0.1
    assert r == pytest.approx(0.31, abs=0.01)  # the thin-prism optimum found by a grid search (docs)


@pytest.mark.slow
def test_misregistration_costs_slopes_not_intensities_and_oversampling_recovers():
    # paper Sec. 7.4 (Bond et al. 2020): half a pixel of mis-registration costs slopes
    # high-order sensitivity; full-frame intensities do not care; oversampling lets the
    # quadrants be re-registered to the nearest (finer) pixel
    ds = registration_part("ci", shifts=(0.0, 0.5))
    hi = (ds.radial_order >= ds.radial_order.quantile(2 / 3)).values
    rel = ds.relative_sensitivity[..., hi].mean("mode")
    assert float(rel.sel(oversampling=1, signal="slopes", shift=0.5)) < 0.7
    assert float(rel.sel(oversampling=2, signal="slopes", shift=0.5)) > 0.95
    assert float(rel.sel(oversampling=1, signal="intensities", shift=0.5)) > 0.95


@pytest.mark.slow
def test_dispersed_pupils_raise_the_joint_sensitivity_above_the_pixel_nyquist():
    ds = superresolution_part("ci")
    k = ds.frequency.values / ds.attrs["nyquist_cycles_per_pupil"]
    above = k > 1
    # the N-SF11 pyramid spreads the four band images over ~0.5 px
    assert abs(float(ds.image_shift_px.sel(pyramid="N-SF11", band="H"))) > 0.45
    gain = ds.joint_sensitivity.sel(pyramid="N-SF11")[above] / ds.joint_sensitivity.sel(pyramid="achromatic")[above]
    assert float(np.median(gain)) > 1.2
    # one band alone (achromatic) is nearly blind well above its pixel Nyquist frequency: the
    # mode is the alias of one below, reconstructed jointly with it
    alone = ds.band_sensitivity.sel(pyramid="achromatic", band="H")
    assert float(alone[k > 1.2].max()) < 0.1 * float(alone[k < 1].min())
