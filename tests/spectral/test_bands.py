"""Colour bands: standard bands, bands from an MKID energy resolution (paper case 1), colour cases."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from polypwfs.spectral.bands import (
    DEFAULT_LAMBDA0_M,
    STANDARD_BANDS,
    Band,
    bands_from_resolution,
    energy_resolution,
    get_band,
    merge_bands,
    resolve_bands,
)
from polypwfs.spectral.cases import colour_case

DATA = Path(__file__).resolve().parents[1] / "data"


def _case1_table() -> np.ndarray:
    lines = [l for l in (DATA / "case1_bands.csv").read_text().splitlines() if l and not l.startswith("#")]
    rows = list(csv.DictReader(lines))
    return np.array([[float(r["centre_nm"]), float(r["start_nm"]), float(r["end_nm"])] for r in rows]) * 1e-9


# ---------------------------------------------------------------- standard bands
@pytest.mark.parametrize(
    "name, start_um, end_um",
    # UKIRT WFCAM Z, Y and MKO J, H, K edges (physics_checks.md)
    [("Z", 0.83, 0.925), ("Y", 0.97, 1.07), ("J", 1.17, 1.33), ("H", 1.49, 1.78), ("K", 2.03, 2.37)],
)
def test_standard_band_edges(name, start_um, end_um):
    b = get_band(name)
    assert b.start_m == pytest.approx(start_um * 1e-6, rel=1e-12)
    assert b.end_m == pytest.approx(end_um * 1e-6, rel=1e-12)


def test_standard_band_centres_inside_and_sorted():
    # J, H, K centres are the Tokunaga & Vacca (2005) isophotal wavelengths of the zero points
    assert get_band("J").centre_m == pytest.approx(1.250e-6)
    assert get_band("H").centre_m == pytest.approx(1.644e-6)
    assert get_band("K").centre_m == pytest.approx(2.198e-6)
    centres = [b.centre_m for b in STANDARD_BANDS.values()]
    assert centres == sorted(centres)


def test_unknown_band_lists_known():
    with pytest.raises(ValueError, match=r"unknown band 'Q'.*V, R, I, Z, Y, J, H, K"):
        get_band("Q")


# ---------------------------------------------------------------- energy resolution law
def test_energy_resolution_law():
    # R = R0 at lambda0; constant dE (alpha = 1): R halves when lambda doubles; Fano: 1/sqrt(2)
    assert energy_resolution(400e-9, 20.0, lambda0_m=400e-9) == pytest.approx(20.0)
    assert energy_resolution(800e-9, 20.0, lambda0_m=400e-9) == pytest.approx(10.0)
    assert energy_resolution(800e-9, 20.0, alpha=0.5, lambda0_m=400e-9) == pytest.approx(20 / np.sqrt(2))


# ---------------------------------------------------------------- case 1 of the paper
def test_case1_reproduces_paper_table_within_1p5_percent():
    table = _case1_table()  # (6, 3): centre, start, end [m]
    bands = bands_from_resolution(19, 800e-9, 1800e-9)
    assert len(bands) == len(table) == 6
    ours = np.array([[b.centre_m, b.start_m, b.end_m] for b in bands])
    edge_err = np.abs(ours[:, 1:] / table[:, 1:] - 1)
    assert edge_err.max() < 0.015
    # the edge rule reproduces far better than required: every edge and centre within 0.4%
    assert edge_err.max() < 0.004
    assert np.abs(ours[:, 0] / table[:, 0] - 1).max() < 0.004


def test_case1_bands_are_contiguous_and_one_fwhm_wide():
    bands = bands_from_resolution(19, 800e-9, 1800e-9)
    for a, b in zip(bands[:-1], bands[1:]):
        assert a.end_m == b.start_m
        # centres one FWHM (= lambda / R at the lower centre) apart
        fwhm = a.centre_m / energy_resolution(a.centre_m, 19)
        assert b.centre_m - a.centre_m == pytest.approx(fwhm, rel=1e-12)
    # a seventh band (centre + FWHM) would end beyond 1800 nm
    last = bands[-1]
    nxt = last.centre_m + last.centre_m / energy_resolution(last.centre_m, 19)
    assert nxt + 0.5 * nxt / energy_resolution(nxt, 19) > 1800e-9
    assert [b.name for b in bands] == ["B1", "B2", "B3", "B4", "B5", "B6"]


def test_lambda0_choice_matters():
    # with lambda0 = 400 nm (R0 * lambda0 = 7.6 um) the sixth band would end beyond 1800 nm
    assert len(bands_from_resolution(19, 800e-9, 1800e-9, lambda0_m=400e-9)) == 5
    assert DEFAULT_LAMBDA0_M == pytest.approx(410e-9)


def test_fano_limited_bands_are_narrower_at_long_wavelength():
    const_de = bands_from_resolution(19, 800e-9, 1800e-9, alpha=1.0)
    fano = bands_from_resolution(19, 800e-9, 1800e-9, alpha=0.5)
    assert len(fano) > len(const_de)
    # FWHM proportional to lambda^1.5 for alpha = 0.5
    w = np.array([b.width_m for b in fano[1:-1]])
    c = np.array([b.centre_m for b in fano[1:-1]])
    slope = np.polyfit(np.log(c), np.log(w), 1)[0]
    assert slope == pytest.approx(1.5, abs=0.05)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(R0=-1, start_m=800e-9, end_m=1800e-9), r"R0: .*> 0, got -1"),
        (dict(R0=19, start_m=1800e-9, end_m=800e-9), r"start_m: must satisfy 0 < start < end"),
        (dict(R0=19, start_m=800e-9, end_m=1800e-9, alpha=3), r"alpha: .*\[0, 2\], got 3"),
        (dict(R0=1, start_m=800e-9, end_m=900e-9), r"R0: no band of one FWHM"),
    ],
)
def test_bands_from_resolution_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        bands_from_resolution(**kwargs)


# ---------------------------------------------------------------- colour cases
def test_colour_cases():
    assert [b.name for b in colour_case(2)] == ["Z", "Y", "J", "H"]
    assert [b.name for b in colour_case(4)] == ["Z", "Y"]
    assert [b.name for b in colour_case(5)] == ["J", "H"]
    assert len(colour_case(1)) == 6
    zy, jh = colour_case(3)
    assert (zy.name, jh.name) == ("Z+Y", "J+H")
    assert (zy.start_m, zy.end_m) == (0.83e-6, 1.07e-6)
    assert (jh.start_m, jh.end_m) == (1.17e-6, 1.78e-6)
    # the groups collect light only in their members: 95 + 100 nm and 160 + 290 nm
    assert zy.width_m == pytest.approx(195e-9)
    assert jh.width_m == pytest.approx(450e-9)
    assert zy.segments == ((0.83e-6, 0.925e-6), (0.97e-6, 1.07e-6))


@pytest.mark.parametrize("n", [0, 6, -1, "2"])
def test_unknown_colour_case(n):
    with pytest.raises(ValueError, match=r"pyramid\.colour_case: .*allowed: 1-5"):
        colour_case(n)


def test_resolve_bands_and_config_use_cases():
    from polypwfs.config import SystemConfig

    assert resolve_bands([], colour_case=3)[0].name == "Z+Y"
    assert resolve_bands(["Z+Y", "J"])[0].members == (get_band("Z"), get_band("Y"))
    cfg = SystemConfig.model_validate({"pyramid": {"colour_case": 1}})
    assert cfg.pyramid.colour_case == 1
    with pytest.raises(ValueError, match="sorted"):
        resolve_bands(["H", "Z"])


def test_merge_rejects_overlap():
    with pytest.raises(ValueError, match="overlap"):
        merge_bands([get_band("I"), get_band("Z")])


# ---------------------------------------------------------------- sub-wavelengths
def test_flat_sub_wavelengths():
    j = get_band("J")
    wl, w = j.sample_wavelengths(4)
    np.testing.assert_allclose(wl, [1.19e-6, 1.23e-6, 1.27e-6, 1.31e-6], rtol=1e-12)
    np.testing.assert_allclose(w, 0.25)
    wl1, w1 = j.sample_wavelengths(1)
    assert wl1[0] == j.centre_m and w1[0] == 1.0
    with pytest.raises(ValueError, match="wavelengths_per_band"):
        j.sample_wavelengths(0)


def test_group_sub_wavelengths_stay_inside_members():
    zy = colour_case(3)[0]
    wl, w = zy.sample_wavelengths(4)
    # 195 nm of light-collecting width in 4 slices of 48.75 nm; none falls in the 925-970 nm gap
    assert not np.any((wl > 0.925e-6) & (wl < 0.97e-6))
    np.testing.assert_allclose(wl, [854.375e-9, 903.125e-9, 996.875e-9, 1045.625e-9], rtol=1e-12)


class _PowerLaw:
    """n(lambda) = lambda^p, integrated analytically."""

    def __init__(self, p: float) -> None:
        self.p = p

    def integrate(self, a, b):
        a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
        q = self.p + 1
        return (b**q - a**q) / q


def test_spectrum_weighted_sub_wavelengths():
    h = get_band("H")
    wl, w = h.sample_wavelengths(2, _PowerLaw(-4.0))  # a steep blue (Rayleigh-Jeans-like) photon spectrum
    edges = np.array([1.49e-6, 1.635e-6, 1.78e-6])
    expected = (edges[1:] ** -3 - edges[:-1] ** -3) / -3
    np.testing.assert_allclose(w, expected / expected.sum(), rtol=1e-12)
    assert w[0] > 0.55  # the blue half holds well over half of the photons
    # a flat photon spectrum gives the flat weights
    np.testing.assert_allclose(h.sample_wavelengths(5, _PowerLaw(0.0))[1], 0.2, rtol=1e-12)


def test_band_validation():
    with pytest.raises(ValueError, match="edges"):
        Band("X", 1e-6, 0.9e-6, 0.95e-6)
    with pytest.raises(ValueError, match="centre"):
        Band("X", 1e-6, 1.1e-6, 1.2e-6)


# ---------------------------------------------------------------- monochromatic bands
def test_monochromatic_band_by_wavelength():
    from polypwfs.spectral.bands import MONOCHROMATIC_WIDTH_M, monochromatic_band

    b = get_band("1250nm")
    assert b.name == "1250nm" and b.centre_m == 1.25e-6
    assert b.end_m - b.start_m == pytest.approx(MONOCHROMATIC_WIDTH_M, rel=1e-9)
    assert get_band("1.25um") == b == get_band(" 1250 NM ") == monochromatic_band(1.25e-6)
    assert b.sample_wavelengths(1)[0].tolist() == [1.25e-6]
    # sorted with the standard bands, and rejected where it overlaps one
    assert [x.name for x in resolve_bands(["Z", "1100nm", "H"])] == ["Z", "1100nm", "H"]
    with pytest.raises(ValueError, match="overlap"):
        resolve_bands(["J", "1300nm"])
    with pytest.raises(ValueError, match=r"between 100 nm and 20 um \(got 50 nm\)"):
        get_band("50nm")
    with pytest.raises(ValueError, match=r"unknown band '1250'.*or a wavelength such as 1250nm"):
        get_band("1250")


def test_monochromatic_band_in_a_configuration():
    from polypwfs.config import load_preset

    cfg = load_preset("demo").updated(**{"pyramid.bands": ["1500nm"], "optical_gain.tracking": False,
                                         "optical_gain.compensation": False})
    assert [b.centre_m for b in resolve_bands(cfg.pyramid.bands)] == [1.5e-6]
