"""Closed loop against the fitting + servo-lag expectation, determinism, telemetry layout."""

import json

import numpy as np
import pytest
import xarray as xr

from polypwfs.config import validate_config
from polypwfs.simulation.budget import expected_residual
from polypwfs.simulation.loop import build, run
from polypwfs.simulation.outputs import write_run
from polypwfs.simulation.telemetry import TelemetryError, load_telemetry

SMALL = {
    "name": "small",
    "seed": 3,
    "telescope": {"diameter": "4 m", "resolution": 64},
    "atmosphere": {"r0": "15 cm", "L0": "25 m", "profile": "single", "single_layer_wind_speed": "10 m/s"},
    "pyramid": {"bands": ["H"], "n_pixels": 16, "modulation": 3.0},
    "dm": {"n_actuators": 17, "n_modes": 150},
    "control": {"frame_rate": "1000 Hz", "gain": 0.4, "delay": 2},
    "run": {"duration": "0.5 s", "settle_time": "0.1 s", "psf_every": 2},
}


def small(**changes):
    cfg = validate_config(SMALL)
    return cfg.updated(**changes) if changes else cfg


@pytest.mark.parametrize("bands", [["H"], ["Z"], ["Z", "Y", "J", "H"]])
def test_noise_free_residual_is_fitting_plus_servo_lag(bands):
    """docs/simulation.md: sigma^2 = fitting (KL eigenvalues) + servo-lag (RTF x open-loop PSDs);
    a bright star well inside the linear range (r0 = 15 cm on 4 m, OG ~ 1)."""
    system = build(small(**{"pyramid.bands": bands}))
    result = run(system)
    budget = expected_residual(system)
    # the claim (CHANGELOG, docs/simulation.md): within 2%; measured +0.3% (H, 72.50 nm), +1.7%
    # (Z, 73.55 nm: more aliasing at the shortest wavelength), +0.2% (Z+Y+J+H, 72.43 nm) against 72.31 nm
    assert result.summary["residual_rms_nm"] == pytest.approx(budget["total_nm"], rel=0.02)
    assert result.summary["strehl_k"] == pytest.approx(budget["strehl"], abs=0.01)
    # the PSF Strehl and the Marechal mean agree at this Strehl
    assert result.summary["strehl_k"] == pytest.approx(result.summary["strehl_k_marechal"], abs=0.01)


def test_same_seed_same_results_and_reset_replays():
    cfg = small(**{"run.duration": "0.1 s", "run.settle_time": "0.02 s"})
    a = run(build(cfg))
    system = build(cfg)
    b = run(system)
    np.testing.assert_array_equal(a.telemetry["c_band"].values, b.telemetry["c_band"].values)
    np.testing.assert_array_equal(a.telemetry["residual_rms_nm"].values, b.telemetry["residual_rms_nm"].values)
    system.reset()
    c = run(system)
    np.testing.assert_array_equal(b.telemetry["commands"].values, c.telemetry["commands"].values)
    other = run(build(cfg.updated(seed=4)))
    assert not np.array_equal(other.telemetry["c_band"].values, a.telemetry["c_band"].values)


def test_telemetry_layout_round_trip(tmp_path):
    cfg = small(**{"pyramid.bands": ["J", "H"], "run.duration": "0.05 s", "run.settle_time": "0.01 s"})
    system = build(cfg)
    result = run(system)
    write_run(tmp_path, system, result, report=True)
    ds = load_telemetry(tmp_path / "telemetry.nc")
    assert ds["c_band"].dims == ("time", "band", "mode")
    assert ds["c_poly"].dims == ("time", "mode") and ds["commands"].dims == ("time", "mode")
    assert list(ds["band"].values) == ["J", "H"]
    np.testing.assert_allclose(ds["wavelength"].values, [1.25e-6, 1.644e-6])
    assert ds["radial_order"].values[0] == 0 and ds["radial_order"].values[1] == 1
    np.testing.assert_allclose(np.diff(ds["time"].values), 1e-3)
    # every coordinate and variable says what it is and in which unit; the global frame rate too
    for name in ("time", "band", "wavelength", "mode", "radial_order", *ds.data_vars):
        assert ds[name].attrs["long_name"] and ds[name].attrs["units"], name
    assert ds["time"].attrs["units"] == "s" and ds["radial_order"].attrs["units"] == "1"
    assert ds.attrs["frame_rate"] == 1000.0 and ds.attrs["frame_rate_units"] == "Hz"
    assert "frame rate" in ds.attrs["frame_rate_long_name"]
    assert "atmosphere" in ds.attrs["config"]
    # c_poly is the equal-weight mean of the bands (no OG compensation)
    np.testing.assert_allclose(ds["c_poly"].values, ds["c_band"].values.mean(axis=1), rtol=1e-5, atol=1e-15)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {"strehl_k", "residual_rms_nm", "frames", "seed", "wall_s"} <= set(summary)
    assert summary["frames"] == ds.sizes["time"] == 50
    assert (tmp_path / "report.html").exists() and (tmp_path / "strehl.png").exists()


def test_bad_telemetry_is_rejected(tmp_path):
    path = tmp_path / "t.nc"
    xr.Dataset({"c_poly": (("time", "mode"), np.zeros((3, 2)))}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(TelemetryError, match="missing variable 'c_band'"):
        load_telemetry(path)
    with pytest.raises(TelemetryError, match="not found"):
        load_telemetry(tmp_path / "nope.nc")
    (tmp_path / "junk.nc").write_text("not a netcdf file")
    with pytest.raises(TelemetryError, match="not a readable"):
        load_telemetry(tmp_path / "junk.nc")


def test_interaction_matrices_as_fits(tmp_path):
    from astropy.io import fits

    system = build(small(**{"pyramid.bands": ["J", "H"], "dm.n_modes": 20}))
    path = tmp_path / "im.fits"
    system.interaction.to_fits(path)
    with fits.open(path) as hdul:
        assert [h.name for h in hdul[1:]] == ["J", "H"]
        assert hdul["H"].header["WAVELEN"] == pytest.approx(1.644e-6)
        np.testing.assert_allclose(hdul["J"].data, system.interaction.matrix[0], rtol=1e-6)
    # the reconstructor inverts the interaction matrix of each band
    eye = np.einsum("bms,bsn->bmn", system.reconstructor, system.interaction.matrix)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(20), eye.shape), atol=1e-4)


def test_photon_noise_compensation_uses_noise_optimal_weights(tmp_path):
    """Steps i-iii with photon noise: weights w = sigma^-2 / sum sigma^-2 (sigma^2 through R / g)
    lower the propagated noise of c_poly below equal weights."""
    from polypwfs.optical_gain.compensation import OpticalGainCompensator
    from polypwfs.optical_gain.lut import load_or_build_lut
    from polypwfs.reconstruction.noise import combined_variance, equal_weights, propagated_noise_variance

    cfg = small(**{
        "pyramid.bands": ["Z", "J", "H"], "dm.n_modes": 60,
        "source.magnitude": 11.0, "source.spectral_type": "G2V", "source.magnitude_band": "H",
        "optical_gain.tracking": True, "optical_gain.compensation": True, "optical_gain.method": "tls",
        "optical_gain.window": "0.1 s", "optical_gain.update_period": "0.1 s",
        "run.duration": "0.3 s",
    })
    system = build(cfg)
    lut = load_or_build_lut(cfg, np.geomspace(0.05, 0.4, 12), tmp_path, basis=system.basis)
    comp = OpticalGainCompensator(system, lut)
    run(system, step_hook=comp)
    w = system.weights
    # r0 tracked with photon noise from three 50-frame TLS windows at H = 11: single updates
    # scatter widely (measured 15.2, 6.7, 13.7 cm for seed 3 before the band-response-weighted
    # LUT and the clamp/hold compensator; 10.5 cm median after, true 15 cm). The accuracy of noisy
    # tracking is tested on longer windows in tests/optical_gain/test_noisy_loop.py (TLS within
    # 10%, less biased than LSQ); here: three updates inside the LUT, median within a factor 1.6
    r0 = np.array(comp.record.r0)
    assert r0.size == 3  # one update per 0.1 s period over 0.3 s
    assert np.all((r0 >= 0.05) & (r0 <= 0.4))
    assert 0.15 / 1.6 <= np.median(r0) <= 0.15 * 1.6
    np.testing.assert_allclose(w.sum(axis=0), 1.0)
    assert not np.allclose(w, 1 / 3)
    valid = system.sensor.signal.valid
    photons = system.sensor.reference_frames.sum(axis=(-2, -1))
    var = propagated_noise_variance(system.reconstructor, system.sensor.reference_frames[:, valid], photons, system.optical_gains)
    assert combined_variance(w, var).sum() < combined_variance(equal_weights(3, 60), var).sum()


def test_reset_seed_reseeds_turbulence_and_noise():
    """AOSystem.reset(seed=s) gives the run of build(config with seed s) (ideal detector: no
    random pixel maps), and differs from the original seed."""
    cfg = small(**{"run.duration": "0.04 s", "run.settle_time": "0.01 s", "source.magnitude": 10.0})
    system = build(cfg)
    a = run(system)
    system.reset(seed=4)
    b = run(system)
    c = run(build(cfg.updated(seed=4)))
    np.testing.assert_array_equal(b.telemetry["c_band"].values, c.telemetry["c_band"].values)
    assert not np.array_equal(a.telemetry["c_band"].values, b.telemetry["c_band"].values)
    assert system.config.seed == 4


def test_kept_psf_gain_model_weights_bands_with_the_star_after_a_reset():
    """AOSystem.optical_gain_model() is kept across resets; its band weights A[b, j] (photons of
    wavelength j in band b: the MKID's leakage weighted by the star) must follow a new spectral
    type, as a fresh model's do (the reviewer's case: they kept the first star's, off by 0.008)."""
    from polypwfs.optical_gain.lut import PSFGains

    cfg = small(**{"pyramid.bands": ["J", "H"], "pyramid.wavelengths_per_band": 1, "detector.kind": "mkid",
                   "source.spectral_type": "A0V", "source.magnitude": 9.0, "dm.n_modes": 40})
    system = build(cfg)
    first = system.optical_gain_model().band_matrix.copy()
    system.reset(**{"source.spectral_type": "M5V"})
    kept = system.optical_gain_model().band_matrix
    fresh = PSFGains.from_system(system).band_matrix
    np.testing.assert_allclose(kept, fresh, rtol=0, atol=1e-15)
    assert np.max(np.abs(fresh - first)) > 1e-3  # the star's colour does move the weights
