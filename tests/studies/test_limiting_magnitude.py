"""limiting_magnitude (H11) and residual_psd (H12): the definitions on hand-made curves, the
judges on hand-made headlines, and the directions of both claims on the ci-size sweep."""

import json

import numpy as np
import pytest
import xarray as xr

from polypwfs.studies import get_study
from polypwfs.studies.claims import load_claims
from polypwfs.studies.limiting_magnitude import POLY, analyse, judge_h11, limiting_magnitude
from polypwfs.studies.residual_psd import analyse as analyse_psd
from polypwfs.studies.residual_psd import judge_h12

MAGS = np.arange(8.0, 15.01, 0.5)


def _strehl(m, m50, bright=0.8):
    """A logistic Strehl curve equal to bright/2 at m50 (a hand-made limiting magnitude)."""
    return bright / (1 + np.exp((np.asarray(m) - m50) / 0.4))


def _results(m50: dict, psd_scale: dict | None = None, comps=(True, False), r0s=(0.08, 0.16)) -> xr.Dataset:
    """A results.nc-like Dataset: grid (compensation, r0, magnitude) x zip (sensor) x repeat."""
    sensors = ["Z,Y,J,H", "H", "Z"]
    labels = [POLY, "H", "Z"]
    shape = (len(comps), len(r0s), MAGS.size, 3, 1)
    s = np.empty(shape)
    for z, name in enumerate(labels):
        s[:, :, :, z, 0] = _strehl(MAGS, m50[name])
    freq = np.arange(33) * 0.05  # the padding-2 ring axis of a 10 m pupil [cycles/m]
    psd = np.empty(shape + (freq.size,))
    for z, name in enumerate(labels):
        psd[..., z, 0, :] = (psd_scale or {}).get(name, 1.0) * (1 + freq) ** -2
    dims = ("optical_gain_compensation", "atmosphere_r0", "source_magnitude", "zip", "repeat")
    return xr.Dataset(
        {"strehl_k": (dims, s), "status": (dims, np.zeros(shape, np.int8)), "psd": (dims + ("psd_frequency",), psd)},
        coords={"optical_gain_compensation": list(comps), "atmosphere_r0": list(r0s), "source_magnitude": MAGS,
                "pyramid_bands": ("zip", sensors), "repeat": [0], "psd_frequency": freq},
    )


# ---------------------------------------------------------------- definitions
def test_limiting_magnitude_interpolates_the_first_crossing():
    m = np.array([8.0, 9.0, 10.0, 11.0])
    # 0.8, 0.6, 0.2, 0.1 against 0.4: the crossing is half way between 9 and 10 (linear)
    assert limiting_magnitude(m, np.array([0.8, 0.6, 0.2, 0.1]), 0.4) == (9.5, "none")
    # a later rise above the level (noise) does not move the first crossing
    assert limiting_magnitude(m, np.array([0.8, 0.6, 0.2, 0.5]), 0.4) == (9.5, "none")
    # never below: a lower bound at the faintest magnitude; below at once: an upper bound
    assert limiting_magnitude(m, np.full(4, 0.5), 0.4) == (11.0, "above")
    assert limiting_magnitude(m, np.full(4, 0.3), 0.4) == (8.0, "below")
    # failed runs (NaN) are skipped
    assert limiting_magnitude(m, np.array([0.8, np.nan, 0.2, 0.1]), 0.4)[0] == pytest.approx(8 + 0.4 / 0.6 * 2)


def test_analyse_reads_the_shifts_with_their_sign():
    # the polychromatic curve 1.2 mag fainter than H, 2.0 mag fainter than Z (equal bright Strehl,
    # so the level 0.5 x 0.8 is each logistic's own midpoint, up to its tail at 8 mag)
    h = analyse(_results({POLY: 13.2, "H": 12.0, "Z": 11.2}))
    assert h["shift_vs_H_mag"] == pytest.approx(1.2, abs=0.02) and h["shift_vs_H_bound"] == "exact"
    assert h["shift_vs_Z_mag"] == pytest.approx(2.0, abs=0.02) and h["shift_vs_Z_bound"] == "exact"
    assert h["r0_16cm_nocomp"]["shift_h_vs_z_mag"] == pytest.approx(0.8, abs=0.02)
    # the opposite order gives negative shifts
    h = analyse(_results({POLY: 11.0, "H": 12.0, "Z": 13.0}))
    assert h["shift_vs_H_mag"] < -0.9 and h["shift_vs_Z_mag"] < -1.9
    # runs that lost lock (residual rms above half the K wavelength) are listed
    res = _results({POLY: 13.2, "H": 12.0, "Z": 11.2})
    res["residual_rms_nm"] = xr.full_like(res["strehl_k"], 200.0)
    res["residual_rms_nm"].loc[{"source_magnitude": [14.5, 15.0]}] = 5000.0
    panel = analyse(res)["r0_8cm_comp"]
    assert panel["lost_lock_magnitudes_h"]["H"] == [14.5, 15.0] and panel["lost_lock_magnitudes_h"][POLY] == [14.5, 15.0]
    # a polychromatic curve beyond the range: a lower bound
    h = analyse(_results({POLY: 19.0, "H": 12.0, "Z": 11.0}))
    assert h["r0_8cm_comp"]["censored"][POLY] == "above" and h["shift_vs_H_bound"] == "lower"
    assert h["shift_vs_H_mag"] == pytest.approx(3.0)


def test_psd_ratios_in_the_correction_band():
    h = analyse_psd(_results({POLY: 13, "H": 12, "Z": 11}, psd_scale={POLY: 1.0, "H": 1.8, "Z": 3.8}))
    for m in ("H10.5", "H12.5"):
        assert h[m]["max_ratio_H"] == pytest.approx(1.8) and h[m]["band_ratio_H"] == pytest.approx(1.8)
        assert h[m]["max_ratio_Z"] == pytest.approx(3.8)
        # the band starts at 1/D = 0.1 m^-1 (the second ring of the padding-2 axis)
        assert h[m]["f_min_per_m"] == pytest.approx(0.1)
    # a polychromatic PSD above the others gives ratios below 1
    h = analyse_psd(_results({POLY: 13, "H": 12, "Z": 11}, psd_scale={POLY: 2.0, "H": 1.0, "Z": 1.0}))
    assert h["H10.5"]["band_ratio_H"] == pytest.approx(0.5) and h["H12.5"]["max_ratio_Z"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="no H = 10.5 runs"):
        analyse_psd(_results({POLY: 13, "H": 12, "Z": 11}).sel(source_magnitude=[8.0, 9.0]))


# ---------------------------------------------------------------- judges
def _h11(dh, dz, bh="exact", bz="exact"):
    return {"limiting_magnitude": {"shift_vs_H_mag": dh, "shift_vs_H_bound": bh, "shift_vs_Z_mag": dz, "shift_vs_Z_bound": bz}}


@pytest.mark.parametrize("dh, dz, bh, bz, status", [
    (1.2, 2.0, "exact", "exact", "reproduced"),      # the paper: >= 1 vs H, ~2 vs Z
    (0.8, 1.6, "exact", "exact", "reproduced"),      # inside the tolerances (0.75; 1.5-2.5)
    (1.5, 3.0, "exact", "exact", "partly"),          # vs Z too large
    (0.4, 0.9, "exact", "exact", "partly"),          # right direction, too small
    (1.6, 2.2, "lower", "lower", "partly"),          # poly beyond the range: vs Z undecided above
    (1.6, 1.8, "lower", "exact", "reproduced"),      # a lower bound meeting a lower threshold counts
    (-0.3, 1.0, "exact", "exact", "not reproduced"),  # H extends further than polychromatic
    (0.5, -0.5, "exact", "exact", "not reproduced"),
    (None, 2.0, "unknown", "exact", "not reproduced"),
])
def test_judge_h11(dh, dz, bh, bz, status):
    assert judge_h11(_h11(dh, dz, bh, bz)).status == status


def test_judge_h11_on_analysed_hand_made_curves():
    assert judge_h11({"limiting_magnitude": analyse(_results({POLY: 13.2, "H": 12.0, "Z": 11.2}))}).status == "reproduced"
    assert judge_h11({"limiting_magnitude": analyse(_results({POLY: 11.0, "H": 12.0, "Z": 13.0}))}).status == "not reproduced"


def _h12(scale_h10, scale_z10, scale_h12, scale_z12, band=None):
    e = lambda mh, mz: {"max_ratio_H": mh, "max_ratio_Z": mz, "band_ratio_H": band or mh, "band_ratio_Z": band or mz}  # noqa: E731
    return {"residual_psd": {"H10.5": e(scale_h10, scale_z10), "H12.5": e(scale_h12, scale_z12)}}


@pytest.mark.parametrize("ratios, band, status", [
    ((1.8, 3.8, 2.2, 4.5), None, "reproduced"),       # the paper's numbers
    ((1.3, 5.0, 1.6, 3.1), None, "reproduced"),       # each within x/÷1.5
    ((1.1, 1.3, 1.1, 1.4), None, "partly"),            # lower, by less than the paper
    ((1.8, 3.8, 2.2, 4.5), 0.9, "not reproduced"),     # a maximum over noise, but no lower variance
    ((0.7, 0.8, 0.9, 0.6), None, "not reproduced"),    # polychromatic highest
])
def test_judge_h12(ratios, band, status):
    assert judge_h12(_h12(*ratios, band=band)).status == status


def test_claims_registered():
    claims = load_claims()
    assert claims["H11"].studies == ("limiting_magnitude",) and claims["H12"].studies == ("residual_psd",)


# ---------------------------------------------------------------- the ci sweep
@pytest.fixture(scope="module")
def ci_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("limiting_magnitude")
    lm, results = get_study("limiting_magnitude").run(out, size="ci")
    psd, again = get_study("residual_psd").run(out / "residual_psd", size="ci", sweep_dir=out)
    return out, lm, psd, results, again


@pytest.mark.slow
def test_ci_polychromatic_extends_the_limiting_magnitude(ci_runs):
    out, lm, _, results, _ = ci_runs
    assert int(results["status"].sum()) == 0
    panel = lm["r0_8cm_comp"]
    # polychromatic >= H >= Z in limiting magnitude (paper H11). The single-band curves cross the
    # level inside the range; the polychromatic one may stay above it (then its shifts are lower
    # bounds, which is what the claim's direction needs). Measured (0.5 s ci runs, docs/studies.md):
    # 14.40, 12.76, 12.09, shifts +1.64 vs H, +2.31 vs Z, H - Z = +0.67 mag.
    assert panel["censored"]["H"] == "none" and panel["censored"]["Z"] == "none"
    assert lm["shift_vs_H_bound"] in ("exact", "lower") and lm["shift_vs_Z_bound"] in ("exact", "lower")
    assert lm["shift_vs_H_mag"] > 0.25 and lm["shift_vs_Z_mag"] > lm["shift_vs_H_mag"]
    assert panel["shift_h_vs_z_mag"] > 0.2
    assert json.loads((out / "headline.json").read_text()) == json.loads(json.dumps(lm))
    assert (out / "figure.png").stat().st_size > 10_000


@pytest.mark.slow
def test_ci_polychromatic_has_the_lowest_residual_psd(ci_runs):
    out, _, psd, _, again = ci_runs
    # residual_psd analyses the same runs: nothing recomputed
    assert json.loads(again.attrs["summary"])["computed"] == 0
    # measured: band-integrated H/poly 1.77 and 1.55, Z/poly 2.21 and 4.42 at H = 10.5 and 12.5
    for m in ("H10.5", "H12.5"):
        for name in ("H", "Z"):
            assert psd[m][f"band_ratio_{name}"] > 1.2 and psd[m][f"max_ratio_{name}"] > psd[m][f"band_ratio_{name}"]
    assert (out / "residual_psd" / "figure.png").exists()
