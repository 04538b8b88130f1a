"""The optical-gain and noise studies at CI size (H4 og_curves, H5 noise_vs_wavelength, H6
poly_weights): the direction of each claim, the physics it rests on, and the judges' verdicts
on hand-made headlines."""

import json

import numpy as np
import pytest
import xarray as xr

from polypwfs.studies import get_study
from polypwfs.studies.claims import judge, load_claims


# one test per study: under pytest-xdist a module-scoped fixture runs once in every worker that uses it
def _run(name, tmp_path_factory):
    out = tmp_path_factory.mktemp(name)
    table, results = get_study(name).run(out, size="ci")
    assert json.loads((out / "headline.json").read_text()) == json.loads(json.dumps(table))
    assert (out / "figure.png").stat().st_size > 0
    assert int(results["status"].sum()) == 0, results["error"].values
    return table, results


@pytest.fixture(scope="module")
def og(tmp_path_factory):
    return _run("og_curves", tmp_path_factory)


@pytest.fixture(scope="module")
def noise(tmp_path_factory):
    return _run("noise_vs_wavelength", tmp_path_factory)


@pytest.fixture(scope="module")
def poly(tmp_path_factory):
    return _run("poly_weights", tmp_path_factory)


# ---------------------------------------------------------------- H4 og_curves
@pytest.mark.slow
def test_og_curves(og):
    table, results = og
    for kind in ("fixed_angle", "per_wavelength"):
        g = results["optical_gain"].sel(task_modulation=kind, repeat=0).transpose("r0", "band", "mode").values
        # every mode: larger at longer wavelength (bands sorted Z < Y < J < H) and at larger r0
        assert np.all(np.diff(g, axis=1) > 0), kind
        assert np.all(g[1] > g[0]), kind  # r0 = 16 cm vs 8 cm
        assert np.all((g > 0) & (g <= 1.0 + 1e-9)), kind
        low = table[kind]["mean_og_low_order"]
        assert low["8cm"]["Z"] < low["8cm"]["Y"] < low["8cm"]["J"] < low["8cm"]["H"]
        assert all(low["16cm"][b] > low["8cm"][b] for b in "ZYJH")
    # the headline's low-order mean is the mean of the first 10 modes (radial orders <= 3)
    g8z = results["optical_gain"].sel(task_modulation="fixed_angle", repeat=0, r0=0.08, band="Z")
    assert table["n_low_order_modes"] == 10
    assert table["fixed_angle"]["mean_og_low_order"]["8cm"]["Z"] == pytest.approx(float(g8z[:10].mean()), rel=1e-12)
    # 3 lambda/D at every band modulates J and H more than one angle set at Z does: the extra
    # modulation linearises the sensor, so their gains are larger; Z is the same sensor both ways
    fixed, per = (results["optical_gain"].sel(task_modulation=k, repeat=0) for k in ("fixed_angle", "per_wavelength"))
    np.testing.assert_allclose(per.sel(band="Z"), fixed.sel(band="Z"), rtol=1e-9)
    assert float((per.sel(band="H") - fixed.sel(band="H")).mean()) > 0


def _og_headline(z8=0.45, by_lambda=True, by_r0=True):
    low8 = {"Z": z8, "Y": 0.56, "J": 0.67, "H": 0.81}
    return {"og_curves": {"fixed_angle": {
        "mean_og_low_order": {"8cm": low8, "16cm": {"Z": 0.77, "Y": 0.82, "J": 0.88, "H": 0.93}},
        "low_order_increases_with_wavelength": {"8cm": by_lambda, "16cm": True},
        "low_order_increases_with_r0": {"Z": by_r0, "Y": True, "J": True, "H": True},
    }}}


def test_judge_h4():
    c = load_claims()["H4"]
    assert judge(c, _og_headline()).status == "reproduced"
    assert judge(c, _og_headline(z8=0.55)).status == "partly"
    assert judge(c, _og_headline(by_r0=False)).status == "partly"
    assert judge(c, _og_headline(z8=0.7)).status == "not reproduced"
    assert judge(c, _og_headline(by_lambda=False, by_r0=False)).status == "not reproduced"
    assert judge(c, {"og_curves": None}).status == "not run"


# ---------------------------------------------------------------- H5 noise_vs_wavelength
@pytest.mark.slow
def test_noise_vs_wavelength(noise):
    """The claim's direction, then the physics it rests on (one test: one run of the study)."""
    table, results = noise
    lam = table["wavelengths_nm"]
    rms = table["noise_rms_nm"]
    # diffraction-limited: least noise at the shortest wavelength, rising with wavelength
    assert table["lambda_min_nm"]["inf"] == min(lam)
    assert np.all(np.diff(rms["inf"]) > 0)
    # the minimum moves to longer wavelengths as r0 shrinks
    assert table["lambda_min_nm"]["5cm"] > table["lambda_min_nm"]["inf"]
    assert table["lambda_min_nm"]["5cm"] >= table["lambda_min_nm"]["8cm"] >= table["lambda_min_nm"]["16cm"]
    # optical gains < 1 only add noise, more at smaller r0, at every wavelength
    for a, b in (("inf", "16cm"), ("16cm", "8cm"), ("8cm", "5cm")):
        assert np.all(np.array(rms[b]) > np.array(rms[a]))
    # the headline is the root of the summed modal variances, in nm
    v = results["noise_variance_m2"].isel(repeat=0).sel(r0=0.08, task_wavelength_nm=lam[0])
    assert rms["8cm"][0] == pytest.approx(float(np.sqrt(v.sum())) * 1e9, rel=1e-12)

    exact = results["noise_variance_m2"].isel(repeat=0)
    paper = results["noise_variance_paper_m2"].isel(repeat=0)
    # 1/(s^2 N) is a lower bound of the exact propagation through R = IM^+ (Cauchy-Schwarz,
    # docs/noise-and-weights.md), and close to it for a full-frame KL IM (measured 1.02-1.16)
    ratio = (exact / paper).values
    assert np.all(ratio >= 1 - 1e-9) and np.all(ratio < 1.5)
    # sensitivity per radian s = 1 / sqrt(sigma_rad^2 N), diffraction-limited
    lam = results["task_wavelength_nm"].values * 1e-9
    var_rad = paper.sel(r0=np.inf).values * (2 * np.pi / lam[:, None]) ** 2
    s = 1 / np.sqrt(var_rad * 1000.0)
    # high orders: achromatic per radian (physics_checks.md: s ~ 1 above the modulation radius;
    # measured 0.80-0.82 for the demo's last 10 modes, 5.6 cycles/pupil on 20 px per pupil image)
    high = s[:, -10:].mean(axis=1)
    assert np.ptp(high) / high.mean() < 0.05 and 0.6 < high.mean() < 1.1
    # low orders: s ~ 0.77 k / r_mod (physics_checks.md) with r_mod = 3 lambda_Z / lambda
    # [lambda/D]: grows as the modulation shrinks in lambda/D (measured 2.60 vs 2.25 from 0.8 to 1.8 um)
    r_mod = results["modulation_lambda_over_d"].isel(repeat=0).values
    low = s[:, :3].mean(axis=1)
    assert low[-1] / low[0] == pytest.approx(r_mod[0] / r_mod[-1], rel=0.25)
    # the optical gains applied are the LUT's: 1 diffraction-limited, below 1 and rising with r0
    g = results["optical_gain"].isel(repeat=0)
    assert np.all(g.sel(r0=np.inf) == 1)
    assert np.all(g.sel(r0=0.05) < g.sel(r0=0.08)) and np.all(g.sel(r0=0.08) < g.sel(r0=0.16)) and np.all(g.sel(r0=0.16) < 1)


def _noise_headline(inf=800, r16=800, r8=1200, r5=1600):
    return {"noise_vs_wavelength": {"wavelengths_nm": [800.0, 1000.0, 1200.0, 1400.0, 1600.0, 1800.0],
                                    "lambda_min_nm": {"inf": inf, "16cm": r16, "8cm": r8, "5cm": r5}}}


def test_judge_h5():
    c = load_claims()["H5"]
    assert judge(c, _noise_headline()).status == "reproduced"
    assert judge(c, _noise_headline(inf=1000, r16=1000)).status == "partly"  # DL minimum not at the shortest
    assert judge(c, _noise_headline(r8=1800)).status == "partly"  # 8 cm beyond 5 cm: not monotone
    assert judge(c, _noise_headline(r5=800)).status == "not reproduced"  # the opposite sign
    assert judge(c, _noise_headline(inf=1800, r16=1400, r8=1000, r5=800)).status == "not reproduced"


# ---------------------------------------------------------------- H6 poly_weights
@pytest.mark.slow
def test_poly_weights(poly):
    table, results = poly
    rms = table["noise_rms_nm"]
    assert rms["optimal"] < rms["equal"] < min(rms["Z"], rms["J"], rms["H"])
    # diffraction-limited, equal photons: the shortest band is the least noisy (as H5)
    assert rms["Z"] < rms["J"] < rms["H"]
    var = results["noise_variance_m2"].isel(task_photons_per_band=0, repeat=0)
    bands = var.sel(reconstruction=["Z", "J", "H"]).values
    # optimal weights: the inverse-variance combination, 1 / sum(1/sigma^2), no worse than
    # equal weights in every mode; equal weights: sum(sigma^2) / 9
    np.testing.assert_allclose(var.sel(reconstruction="optimal"), 1 / (1 / bands).sum(0), rtol=1e-10)
    np.testing.assert_allclose(var.sel(reconstruction="equal"), bands.sum(0) / 9, rtol=1e-10)
    assert np.all(var.sel(reconstruction="optimal") <= var.sel(reconstruction="equal") * (1 + 1e-12))
    # the paper's Fig. polyRecon: high orders weighted to the short bands, low orders about equal
    hi, lo = table["optimal_weight_mean_high_modes"], table["optimal_weight_mean_low_modes"]
    assert hi["Z"] > hi["J"] > hi["H"]
    assert all(abs(w - 1 / 3) < 0.1 for w in lo.values())


def _poly_headline(z=85.0, j=96.0, h=111.0, equal=56.5, optimal=53.2):
    return {"poly_weights": {"noise_rms_nm": {"Z": z, "J": j, "H": h, "equal": equal, "optimal": optimal}}}


def test_judge_h6():
    c = load_claims()["H6"]
    assert judge(c, _poly_headline()).status == "reproduced"
    assert judge(c, _poly_headline(equal=90.0)).status == "partly"  # equal weights worse than Z alone
    assert judge(c, _poly_headline(optimal=90.0, equal=95.0)).status == "not reproduced"
    assert judge(c, _poly_headline(optimal=60.0, equal=56.5)).status == "not reproduced"  # optimal above equal


def test_bad_task_parameters():
    from polypwfs.config import load_preset
    from polypwfs.studies.noise_vs_wavelength import noise_task
    from polypwfs.studies.og_curves import og_curves_task
    from polypwfs.studies.poly_weights import poly_weights_task

    cfg = load_preset("demo")
    with pytest.raises(ValueError, match=r"task\.wavelength_nm: must lie between 100 and 20000 nm"):
        noise_task(cfg, {"wavelength_nm": 50})
    with pytest.raises(ValueError, match=r"task\.modulation: must be fixed_angle or per_wavelength"):
        og_curves_task(cfg, {"modulation": "both"})
    with pytest.raises(ValueError, match=r"task\.photons_per_band: must be a positive number"):
        poly_weights_task(cfg, {"photons_per_band": 0})
