"""Star-colour bias of a broadband single-band PWFS against the analytic expectation (issue #10.4)."""

import numpy as np
import pytest

from polypwfs.studies.star_colour import _system, analyse_star_colour


@pytest.fixture(scope="module")
def colour():
    return analyse_star_colour(_system("ci"), per_band=2)


def test_high_order_sensitivity_goes_as_one_over_lambda(colour):
    ds, h = colour
    # a phase sensor above the modulation radius: signal per radian achromatic, so per metre of
    # OPD ~ 1/lambda (beta = -1); inside the modulation radius a slope sensor, achromatic in OPD
    # (beta ~ 0). Tolerances: the pupil-plane diffraction pattern also changes with lambda.
    assert h["beta_high_order"] == pytest.approx(-1.0, abs=0.15)
    assert abs(h["beta_low_order"]) < 0.35


def test_red_star_is_under_read_by_the_effective_wavelength_shift(colour):
    ds, h = colour
    lam = h["effective_wavelength_nm"]
    assert lam["M5V"] > lam["A0V"]  # redder star, longer photon-weighted wavelength
    err = h["broadband_gain_error_high_order"]
    # sign: calibrated on A0V, an M5V star reads low at high order
    assert err < -0.05
    # magnitude: first-order expectation g - 1 = beta * d(lambda_eff) / lambda_eff (module docstring
    # of polypwfs.studies.star_colour), with the measured beta; within 15% (second-order terms)
    first_order = h["beta_high_order"] * (lam["M5V"] - lam["A0V"]) / lam["A0V"]
    assert err == pytest.approx(first_order, rel=0.15)
    # and the exact power-law mixture within 5%
    assert err == pytest.approx(h["broadband_gain_error_predicted_high_order"], rel=0.05)
    # the least-squares reconstructor (what the loop applies) sees the same bias
    assert h["broadband_lsq_gain_error_high_order"] == pytest.approx(err, rel=0.05)
    # self-calibration gives exactly unit gain
    g = ds["gain_broadband"].values
    assert np.allclose(np.einsum("ccm->cm", g), 1.0)


def test_per_band_calibration_removes_the_bias(colour):
    ds, h = colour
    # the residual is the colour shift inside one band: at least 20x smaller
    assert abs(h["polychromatic_gain_error_high_order"]) < abs(h["broadband_gain_error_high_order"]) / 20
    assert h["polychromatic_gain_error_max_abs"] < h["broadband_gain_error_max_abs"] / 20
    # an MKID's energy resolution leaks neighbouring bands' photons in colour-dependent
    # proportions: a larger residual than the ideal counter's, still 10x below the broadband
    assert abs(h["polychromatic_gain_error_high_order"]) < abs(h["mkid_polychromatic_gain_error_high_order"])
    assert abs(h["mkid_polychromatic_gain_error_high_order"]) < abs(h["broadband_gain_error_high_order"]) / 10
    # the bias grows monotonically with the colour difference (A0V ... M5V) for the broadband sensor
    hi = ds["radial_order"].values >= 8
    errs = (ds["gain_broadband"].sel(calibration="A0V").values[:, hi] - 1).mean(axis=1)
    assert np.all(np.diff(errs) < 0)


def test_study_products_agree_and_resume(tmp_path):
    import json

    import xarray as xr

    from polypwfs.studies import get_study

    study = get_study("star_colour")
    h = study(tmp_path, size="ci")
    with xr.open_dataset(tmp_path / "results.nc", engine="h5netcdf") as ds:
        hi = ds["radial_order"].values >= 8
        err = float((ds["gain_broadband"].sel(calibration="A0V", observation="M5V").values[hi] - 1).mean())
    assert err == pytest.approx(h["broadband_gain_error_high_order"], rel=1e-9)
    assert (tmp_path / "figure.png").stat().st_size > 1000
    # a completed study is not recomputed: the stored headline comes back
    stored = json.loads((tmp_path / "headline.json").read_text())
    stored["broadband_gain_error_high_order"] = 123.0
    (tmp_path / "headline.json").write_text(json.dumps(stored))
    assert study(tmp_path, size="ci")["broadband_gain_error_high_order"] == 123.0
