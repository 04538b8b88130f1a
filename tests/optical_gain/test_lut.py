"""Optical-gain look-up table: structure, cache, FITS, the paper's trends (H4) and the band-edge rms.

Two configurations:

- ``SMALL``: keck2-paper at reduced size (4 m, 64 px, 16 px per pupil image, 21 actuators,
  60 modes), for the table's structure, cache and trends.
- ``PAPER_GEOMETRY``: the paper's optical configuration (10 m, 50 px per pupil image, 2 samples
  per pixel, the same field stop, modulation 3 lambda/D at Z, 500 controlled modes: the same
  fitting-error band) on a 100 px pupil instead of 200, evaluated for its 20 lowest KL modes.
  At the full configuration (200 px, 500 modes) the Z-band gain of modes 0-9 at r0 = 8 cm is
  0.47 (docs/optical-gains.md).
"""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from polypwfs.config import load_preset
from polypwfs.optical_gain import lut as lut_module
from polypwfs.optical_gain.lut import (
    band_edge_rms,
    build_lut,
    config_key,
    correction_band,
    load_lut,
    load_or_build_lut,
    lut_key,
    lut_to_fits,
)
from polypwfs.optics.dm import DeformableMirror
from polypwfs.optics.modes import kl_basis
from polypwfs.optics.pupil import pupil_from_config

R0 = [0.05, 0.08, 0.16, 0.3]

SMALL = load_preset("keck2-paper").updated(
    **{
        "telescope.diameter": 4.0,
        "telescope.resolution": 64,
        "pyramid.n_pixels": 16,
        "dm.n_actuators": 21,
        "dm.n_modes": 60,
    }
)
PAPER_GEOMETRY = load_preset("keck2-paper").updated(**{"telescope.resolution": 100})


@pytest.fixture(scope="module")
def small_lut() -> xr.Dataset:
    return build_lut(SMALL, R0)


@pytest.fixture(scope="module")
def paper_basis():
    """The 20 lowest KL modes on the 100 px pupil (from a 26-actuator mirror: the same shapes)."""
    pupil = pupil_from_config(PAPER_GEOMETRY.telescope)
    return kl_basis(DeformableMirror(pupil, 10.0, 26), 0.08, 25.0, 20)


def test_table_structure(small_lut):
    ds = small_lut
    assert dict(ds.sizes) == {"r0": 4, "band": 4, "mode": 60}
    assert list(ds["band"].values) == ["Z", "Y", "J", "H"]
    np.testing.assert_allclose(ds["r0"].values, R0)
    assert ds["r0"].attrs["units"] == "m"
    np.testing.assert_allclose(ds["wavelength"].values, [0.8817e-6, 1.0305e-6, 1.25e-6, 1.644e-6])
    np.testing.assert_array_equal(ds["radial_order"].values[:6], [0, 1, 1, 2, 2, 2])
    assert ds.attrs["reference_band"] == "H"
    np.testing.assert_allclose(ds["ratio"].sel(band="H").values, 1.0)
    np.testing.assert_allclose(ds["ratio"].values, (ds["optical_gain"] / ds["optical_gain"].sel(band="H")).values)
    g = ds["optical_gain"].values
    assert np.all((g > 0.1) & (g < 1.0))
    assert ds.attrs["config_hash"] == config_key(SMALL)
    assert ds.attrs["lut_key"] == lut_key(SMALL, R0)
    # correction band of 60 controlled modes on 4 m: a disc of equivalent pitch pi D / (4 sqrt(60))
    assert ds.attrs["cutoff"] == "circular"
    assert ds.attrs["correction_pitch_m"] == pytest.approx(np.pi * 4.0 / (4 * np.sqrt(60)))


@pytest.fixture(scope="module")
def paper_gains(paper_basis) -> np.ndarray:
    """Gains (r0 = 5, 8, 16, 30 cm; Z, Y, J, H; 20 modes) at the paper's optical configuration."""
    return lut_module.FittingErrorGains(PAPER_GEOMETRY, basis=paper_basis).gains(R0)


def test_trends_smaller_at_short_wavelength_and_small_r0(paper_gains):
    """H4 trends: the gains fall at shorter wavelength and at smaller r0, for every mode."""
    g = paper_gains  # (r0, band, mode)
    assert np.all(np.diff(g, axis=0) > 0)  # increasing with r0
    assert np.all(np.diff(g, axis=1) > 0)  # increasing with wavelength
    ratio = g / g[:, -1:]
    assert np.all(ratio[:, :-1] < 1.0)
    assert np.all(np.diff(ratio, axis=0)[:, :-1] > 0)  # ratios -> 1 as the seeing improves
    assert np.all(g[-1] > 0.9) and np.all(g[0, 0] < 0.3)


def test_z_band_low_order_gain_below_half_at_8cm(paper_gains):
    """Paper H4 at the paper's optical configuration: Z-band low-order gains < 0.5 at r0 = 8 cm."""
    low = paper_gains[:, :, :10].mean(axis=-1)  # (r0, band)
    assert 0.3 < low[1, 0] < 0.5  # measured 0.46 (0.47 with 200 px and 500 modes)
    assert low[2, 0] > 0.7  # 16 cm: much closer to 1
    assert low[1, -1] > 0.75  # H band at 8 cm


def test_small_table_is_monotonic_in_r0(small_lut):
    assert np.all(np.diff(small_lut["optical_gain"].values, axis=0) > 0)


def test_band_edge_rms_is_the_studys_standard_absolute_definition():
    """``band_edge_rms`` (the engine's sensor, standard bands, absolute error, uniform weights)
    equals that variant of the og_band_edges study computed from the same gains. Which
    definition reproduces the paper's table is the study's (tests/studies/test_og_band_edges.py)."""
    from polypwfs.studies.og_band_edges import band_edge_wavelengths, edge_errors

    cfg = SMALL.updated(**{"telescope.resolution": 48, "pyramid.n_pixels": 12, "dm.n_actuators": 17, "dm.n_modes": 40})
    pupil = pupil_from_config(cfg.telescope)
    basis = kl_basis(DeformableMirror.from_config(cfg.dm, cfg.telescope, pupil), 0.16, 25.0, 10)
    ours = band_edge_rms(cfg, basis=basis)  # (band, r0, edge)
    wl = band_edge_wavelengths()
    g = lut_module.FittingErrorGains(cfg, wl, basis=basis).gains([0.08, 0.16])
    gains = xr.DataArray(g, dims=("r0", "wavelength", "mode"), coords={"r0": [0.08, 0.16], "wavelength": wl})
    study = edge_errors(gains, basis.variances).sel(band_set="standard", error_kind="absolute", weighting="uniform")
    np.testing.assert_allclose(ours.values, study.transpose("band", "r0", "edge").values, rtol=1e-9)
    assert ours.values.min() > 1e-3  # the gains do change across every band


def test_cache_reuses_a_table_with_the_same_key(small_lut, tmp_path, monkeypatch):
    first = load_or_build_lut(SMALL, R0, tmp_path)
    files = list(tmp_path.glob("og-lut-*.nc"))
    assert [f.name for f in files] == [f"og-lut-{lut_key(SMALL, R0)}.nc"]
    np.testing.assert_allclose(first["optical_gain"].values, small_lut["optical_gain"].values, rtol=1e-12)

    def no_build(*args, **kwargs):
        raise AssertionError("the cached table should have been used")

    monkeypatch.setattr(lut_module, "build_lut", no_build)
    # r0 and the rest of the atmosphere, the source and the loop are not part of the key
    other = SMALL.updated(**{"atmosphere.r0": 0.2, "atmosphere.mean_wind_speed": 20.0, "control.gain": 0.3})
    again = load_or_build_lut(other, R0, tmp_path)
    xr.testing.assert_identical(again, first)
    # what the table depends on is
    for changes in ({"dm.n_modes": 50}, {"atmosphere.L0": 50.0}, {"pyramid.modulation": 2.0}):
        assert lut_key(SMALL.updated(**changes), R0) != lut_key(SMALL, R0)
    assert lut_key(SMALL, R0[:-1]) != lut_key(SMALL, R0)
    assert lut_key(SMALL, R0, correction="dm") != lut_key(SMALL, R0)
    with pytest.raises(AssertionError, match="cached table"):
        load_or_build_lut(SMALL.updated(**{"dm.n_modes": 50}), R0, tmp_path)


def test_netcdf_and_fits_round_trip(small_lut, tmp_path):
    from astropy.io import fits

    from polypwfs.io import save_dataset

    save_dataset(small_lut, tmp_path / "lut.nc")
    back = load_lut(tmp_path / "lut.nc")
    np.testing.assert_allclose(back["optical_gain"].values, small_lut["optical_gain"].values)
    assert back.attrs["lut_key"] == small_lut.attrs["lut_key"]
    lut_to_fits(small_lut, tmp_path / "lut.fits")
    with fits.open(tmp_path / "lut.fits") as hdus:
        assert hdus[0].data.shape == (4, 4, 60)  # (r0, band, mode) with NAXIS1 = mode
        np.testing.assert_allclose(hdus[0].data, small_lut["optical_gain"].values, rtol=1e-6)
        np.testing.assert_allclose(hdus["RATIO"].data, small_lut["ratio"].values, rtol=1e-6)
        np.testing.assert_allclose(hdus["R0"].data["r0_m"], R0)
        assert [n.strip() for n in hdus["BANDS"].data["name"]] == ["Z", "Y", "J", "H"]
        assert hdus[0].header["LUTKEY"] == small_lut.attrs["lut_key"]


def test_correction_band_of_the_paper():
    paper = load_preset("keck2-paper")
    pitch, cutoff = correction_band(paper)
    assert cutoff == "circular" and pitch == pytest.approx(0.3512, abs=1e-4)  # 500 modes on 10 m
    assert correction_band(paper, "dm") == (pytest.approx(0.2), "square")  # 51 actuators
    # all the DM's modes controlled: the DM's square band
    assert correction_band(paper.updated(**{"dm.n_modes": 2000}))[1] == "square"


@pytest.mark.parametrize("bad", [[], [0.1, 0.05], [0.0, 0.1], [np.nan]])
def test_bad_r0_grid_is_rejected(bad):
    with pytest.raises(ValueError, match="r0:"):
        build_lut(SMALL, bad)
