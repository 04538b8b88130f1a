"""og_band_edges (H13): the band-edge definitions, the self-similar per-wavelength sensor, the
ci study's directions and the judge."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from polypwfs.config import load_preset
from polypwfs.optical_gain.lut import FittingErrorGains
from polypwfs.optics.dm import DeformableMirror
from polypwfs.optics.modes import kl_basis
from polypwfs.optics.pupil import pupil_from_config
from polypwfs.studies import get_study
from polypwfs.studies import og_band_edges as study
from polypwfs.studies.claims import load_claims

DATA = Path(__file__).resolve().parents[1] / "data"

TINY = load_preset("keck2-paper").updated(
    **{"telescope.diameter": 4.0, "telescope.resolution": 48, "pyramid.n_pixels": 12, "dm.n_actuators": 17, "dm.n_modes": 40}
)


def test_paper_table_is_the_reference_copy():
    """study.PAPER is the paper's Table tab:rms_og_colours (tests/data/og_band_edge_rms.csv)."""
    rows = [l.split(",") for l in (DATA / "og_band_edge_rms.csv").read_text().splitlines() if l and not l.startswith("#")]
    ref = {(b, float(r0) / 100, e): float(v) for b, r0, e, v in rows[1:]}
    assert ref == study.PAPER


def test_band_sets():
    s = study.BAND_SETS
    assert s["standard"]["Z"] == pytest.approx((830e-9, 881.7e-9, 925e-9))  # UKIRT Z, Hewett et al. centre
    # contiguous: each band starts where the previous one ends, from 800 nm
    c = s["contiguous"]
    assert c["Z"][0] == pytest.approx(800e-9)
    for lo, hi in zip(study.BANDS, study.BANDS[1:]):
        assert c[hi][0] == pytest.approx(c[lo][2])
    for name in study.BANDS:
        lo, mid, hi = s["midpoint"][name]
        assert mid == pytest.approx(0.5 * (lo + hi))
    wl = study.band_edge_wavelengths()
    assert np.all(np.diff(wl) > 0) and wl.size == len(set(np.round(wl * 1e12)))


def test_edge_errors_of_linear_gains():
    """g_i(lambda) = a_i + s_i lambda: absolute error s_i |c - e|, relative s_i |c - e| / g_i(c),
    weighted rms sqrt(sum w s^2 / sum w) (c - e)."""
    wl = study.band_edge_wavelengths()
    a = np.array([0.1, 0.2, 0.4])
    s = np.array([2e5, 4e5, 1e5])  # per metre
    r0 = np.array([0.08, 0.16])
    g = (a[None, None, :] + s[None, None, :] * wl[None, :, None]) * np.array([1.0, 1.5])[:, None, None]
    gains = xr.DataArray(g, dims=("r0", "wavelength", "mode"), coords={"r0": r0, "wavelength": wl})
    var = np.array([3.0, 1.0, 0.5])
    out = study.edge_errors(gains, var)
    lo, c, hi = study.BAND_SETS["standard"]["J"]
    abs_u = out.sel(band_set="standard", error_kind="absolute", weighting="uniform", band="J", r0=0.08)
    assert float(abs_u.sel(edge="min")) == pytest.approx(np.sqrt(np.mean(s**2)) * (c - lo))
    assert float(abs_u.sel(edge="max")) == pytest.approx(np.sqrt(np.mean(s**2)) * (hi - c))
    abs_v = out.sel(band_set="standard", error_kind="absolute", weighting="variance", band="J", r0=0.16, edge="max")
    assert float(abs_v) == pytest.approx(1.5 * np.sqrt(np.sum(var * s**2) / var.sum()) * (hi - c))
    rel = out.sel(band_set="standard", error_kind="relative", weighting="uniform", band="J", r0=0.16, edge="min")
    assert float(rel) == pytest.approx(np.sqrt(np.mean((s * (c - lo) / (a + s * c)) ** 2)))
    with pytest.raises(ValueError, match="gains: no wavelength"):
        study.edge_errors(gains.isel(wavelength=slice(1, None)), var)


def test_per_wavelength_sensor_is_self_similar():
    """3 lambda/D at every wavelength: one model at lambda_ref with r0 (lambda/lambda_ref)^(6/5)
    gives the gains of one model per wavelength (to rounding)."""
    pupil = pupil_from_config(TINY.telescope)
    basis = kl_basis(DeformableMirror.from_config(TINY.dm, TINY.telescope, pupil), 0.16, 25.0, 12)
    wl = np.array([0.85e-6, 1.25e-6, 1.7e-6])
    r0 = np.array([0.08, 0.16])
    fast = study.per_wavelength_gains(TINY, wl, r0, basis=basis)
    slow = np.stack(
        [FittingErrorGains(TINY.updated(**{"pyramid.modulation_wavelength": w}), [w], basis=basis).gains(r0)[:, 0] for w in wl], 1
    )
    assert np.abs(slow[:, 0] - slow[:, 2]).max() > 0.1  # the gains do change with wavelength
    np.testing.assert_allclose(fast, slow, atol=1e-12)


def test_bad_task_parameters():
    with pytest.raises(ValueError, match="task.modulation"):
        study.band_edge_task(TINY, {"modulation": "fixed"})
    with pytest.raises(ValueError, match="task.correction"):
        study.band_edge_task(TINY, {"modulation": "fixed_angle", "correction": "pitch"})


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("og_band_edges")
    headline = get_study("og_band_edges")(out, size="ci")
    return out, headline, xr.load_dataset(out / "results.nc")


@pytest.mark.slow
def test_ci_study_directions(ci_run):
    out, h, results = ci_run
    assert json.loads((out / "headline.json").read_text()) == h
    assert (out / "figure.png").stat().st_size > 10_000
    variants = h["variants"]
    assert len(variants) == 2 * 2 * 4 * 2 * 2 == len(h["ranking"])
    assert h["chosen"] == h["ranking"][0]
    logs = [variants[k]["max_abs_log_ratio"] for k in h["ranking"]]
    assert logs == sorted(logs)
    for name, v in variants.items():
        # the ratios are the entries over the paper's (Z, 8 cm, lower edge: 0.1261)
        assert v["ratio_to_paper"]["Z"]["8cm_min"] == pytest.approx(v["entries"]["Z"]["8cm_min"] / 0.1261)
        # 3 lambda/D at every wavelength: g depends on lambda only through r0 (lambda/lambda_ref)^(6/5),
        # so stronger turbulence means a larger chromatic change (paper: 8 cm > 16 cm everywhere).
        # (One modulation angle: g(lambda) is not monotonic on this small system; no direction.)
        if name.startswith("per_wavelength/"):
            assert v["orderings"]["r0_8cm_larger"], name
            assert v["orderings"]["lower_edge_larger"], name
    # the lower edge of the contiguous bins is much farther from the centre than the upper edge:
    # the asymmetry is larger than with the filters' own edges, for both correction bands and errors
    assert h["chosen"].startswith("per_wavelength/modes/")  # the closest to the paper: its OG figures' sensor
    for m in ("per_wavelength",):
        for c in study.CORRECTIONS:
            for e in study.ERRORS:
                std = variants[f"{m}/{c}/standard/{e}/uniform"]["asymmetry_range"]
                con = variants[f"{m}/{c}/contiguous/{e}/uniform"]["asymmetry_range"]
                assert con[0] > std[1], (m, c, e)
    # relative errors are larger than absolute ones (g < 1)
    a = variants["fixed_angle/modes/standard/absolute/uniform"]["entries"]["Z"]["8cm_min"]
    r = variants["fixed_angle/modes/standard/relative/uniform"]["entries"]["Z"]["8cm_min"]
    assert r > a
    assert set(results["task_modulation"].values) == set(study.MODULATIONS)
    assert results["optical_gain"].sizes["mode"] == 40


def _headline(ratio_min: float, ratio_max: float, orderings: bool) -> dict:
    name = "per_wavelength/modes/contiguous/relative/uniform"
    return {
        "chosen": name,
        "paper_asymmetry_range": [2.28, 2.67],
        "variants": {name: {
            "ratio_min": ratio_min, "ratio_max": ratio_max,
            "max_abs_log_ratio": max(abs(np.log(ratio_min)), abs(np.log(ratio_max))),
            "asymmetry_range": [2.0, 3.5],
            "orderings": {"lower_edge_larger": orderings, "r0_8cm_larger": orderings, "z_to_h_decreasing": orderings},
        }},
    }


@pytest.mark.parametrize(
    "lo, hi, orderings, status",
    [
        (0.75, 1.28, False, "reproduced"),
        (0.55, 1.9, False, "partly"),
        (0.2, 1.1, True, "partly"),
        (0.2, 1.1, False, "not reproduced"),
        (0.9, 2.5, False, "not reproduced"),
    ],
)
def test_judge_h13(lo, hi, orderings, status):
    c = load_claims()["H13"]
    assert c.studies == ("og_band_edges",)
    v = c.judge({"og_band_edges": _headline(lo, hi, orderings)})
    assert v.status == status
    assert v.numbers["ratio_min"] == lo and v.numbers["ratio_max"] == hi


PAPER_GEOMETRY = load_preset("keck2-paper").updated(**{"telescope.resolution": 100})


@pytest.mark.slow
def test_chosen_definition_against_the_paper():
    """H13 at the paper's optical configuration (10 m, 50 px per pupil image, 3 lambda/D at
    every wavelength, the 500-mode correction band) on a 100 px pupil, its 20 lowest KL modes.

    The chosen definition (per_wavelength/modes/contiguous/relative/uniform: colour bins tiling
    the light from 800 nm, relative error) against the paper's Table tab:rms_og_colours. No
    definition comes within 30% of every entry (docs/optical-gains.md, "Band edges"); this one
    is the closest: measured here each entry 0.81 (Y, 16 cm, upper) to 1.53 (H, 8 cm, lower)
    times the paper's, max |ln ratio| 0.42, lower/upper asymmetry 2.05-3.48 (paper 2.28-2.67),
    against 1.14-1.73 with the filters' own edges (these numbers: `python benchmarks/og_band_edges_variants.py`,
    the same computation, 2026-12-17). The windows are the measured ranges widened by ~10%.
    """
    pupil = pupil_from_config(PAPER_GEOMETRY.telescope)
    basis = kl_basis(DeformableMirror(pupil, 10.0, 26), 0.08, 25.0, 20)
    sets = {k: study.BAND_SETS[k] for k in ("standard", "contiguous")}
    wl = np.unique(np.round([x for s in sets.values() for t in s.values() for x in t], 12))
    g = study.per_wavelength_gains(PAPER_GEOMETRY, wl, study.R0S, basis=basis, reference=0.8817e-6)
    gains = xr.DataArray(g, dims=("r0", "wavelength", "mode"), coords={"r0": list(study.R0S), "wavelength": wl})
    rms = study.edge_errors(gains, np.ones(20), band_sets=sets).sel(weighting="uniform")
    paper = np.array([[[study.PAPER[(b, r, e)] for e in study.EDGES] for r in study.R0S] for b in study.BANDS])
    out = {}
    for bs in sets:
        for ek in study.ERRORS:
            t = rms.sel(band_set=bs, error_kind=ek).transpose("band", "r0", "edge").values
            out[bs, ek] = (t / paper, t[..., 0] / t[..., 1], t)
    ratio, asym, ours = out["contiguous", "relative"]
    assert 0.72 < ratio.min() and ratio.max() < 1.7, ratio
    assert np.abs(np.log(ratio)).max() < 0.5
    assert 1.8 < asym.min() and asym.max() < 3.8, asym
    # the filters' own edges: too little asymmetry, the absolute error too small at the lower edge
    assert out["standard", "relative"][1].max() < 1.9
    assert np.abs(np.log(out["standard", "absolute"][0])).max() > 2 * np.abs(np.log(ratio)).max()
    # the paper's orderings that hold: lower edge > upper edge, 8 cm > 16 cm (Z > Y > J > H does not)
    assert np.all(asym > 1)
    assert np.all(ours[:, 0] > ours[:, 1])
