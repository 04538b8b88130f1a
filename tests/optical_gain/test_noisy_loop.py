"""The photon-noise closed loop (issue 8; paper Secs. 5.5 and 5.6).

The demo system with 60 modes (4 m, Z Y J H, r0 = 8 cm, 500 Hz) on a G2V star: TLS tracking
from the recorded telemetry (``polypwfs track``), and the four control updates i-iv.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from polypwfs.cli import _register_all, app
from polypwfs.config import load_preset
from polypwfs.io import save_dataset
from polypwfs.reconstruction.noise import optimal_weights, propagated_noise_variance
from polypwfs.simulation.loop import build, run

_register_all()
R0 = 0.08  # the demo preset's r0 [m]

NOISY = {
    "detector.kind": "ideal",  # photon noise without the MKID's band leakage and count-rate cap
    "dm.n_modes": 60,
    "run.duration": "0.8 s",
    "run.settle_time": "0.1 s",
    "source.spectral_type": "G2V",
    "source.magnitude_band": "H",
    "optical_gain.window": "0.2 s",
    "optical_gain.update_period": "0.1 s",
    "optical_gain.truth_frames": 0,
}


def noisy(magnitude: float, **changes):
    return load_preset("demo").updated(**{**NOISY, "source.magnitude": magnitude, **changes})


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """Tracking only (no compensation) at H = 11: photon noise of ~90 nm rms per band, as large
    as the residual's high orders (measured, docs/optical-gain-tracking.md)."""
    folder = tmp_path_factory.mktemp("noisy")
    system = build(noisy(11.0, **{"optical_gain.compensation": False}))
    lut = system.optical_gain_lut(folder / "cache")
    result = run(system)
    save_dataset(result.telemetry, folder / "telemetry.nc")
    save_dataset(lut, folder / "lut.nc")
    return folder, result


def _track(folder, *args):
    result = CliRunner().invoke(app, ["track", str(folder / "telemetry.nc"), "--lut", str(folder / "lut.nc"), "--json", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout), result.stderr


def test_tls_tracks_r0_with_less_bias_than_lsq(tracked):
    """Paper Sec. 5.5: the LSQ ratios are biased by the noise in c_poly, TLS with the recorded
    noise variance is not: TLS within 10% of the true r0, and closer than LSQ on the same file."""
    folder, result = tracked
    ds = result.telemetry
    assert ds.attrs["photon_noise"] == 1 and "photons" in ds
    assert float(ds["noise_variance"].min()) > 0
    tls, err = _track(folder, "--method", "tls")
    lsq, _ = _track(folder, "--method", "lsq")
    assert tls["noise_model"] == "noise_variance" and "warning" not in err
    assert tls["r0_m"] == pytest.approx(R0, rel=0.10)
    assert abs(tls["r0_m"] - R0) < abs(lsq["r0_m"] - R0)


def test_tls_fallback_to_photons_warns(tracked, tmp_path):
    folder, _ = tracked
    ds = xr.load_dataset(folder / "telemetry.nc", engine="h5netcdf").drop_vars("noise_variance")
    ds.to_netcdf(tmp_path / "telemetry.nc", engine="h5netcdf")
    (tmp_path / "lut.nc").write_bytes((folder / "lut.nc").read_bytes())
    out, err = _track(tmp_path, "--method", "tls")
    assert out["noise_model"] == "photons-only"
    assert "warning" in err and "photons only" in err


def test_track_refuses_a_lut_of_another_system(tracked, tmp_path):
    folder, _ = tracked
    lut = xr.load_dataset(folder / "lut.nc", engine="h5netcdf")
    lut.attrs["config_hash"] = "0123456789abcdef"
    lut.to_netcdf(tmp_path / "other.nc", engine="h5netcdf")
    result = CliRunner().invoke(app, ["track", str(folder / "telemetry.nc"), "--lut", str(tmp_path / "other.nc")])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "another system" in lines[0] and "--lut" in lines[0]


@pytest.fixture(scope="module")
def steps():
    """Steps i-iv on every update, a bright (H = 8) and a faint (H = 12) star."""
    out = {}
    for mag in (8.0, 12.0):
        cfg = noisy(mag, **{"optical_gain.compensation": True, "optical_gain.method": "tls", "control.optimise_gains": True})
        system = build(cfg)
        out[mag] = (system, run(system))
    return out


def test_steps_i_to_iv(steps):
    for mag, (system, result) in steps.items():
        ds = result.telemetry
        # at H = 12 the late fits may drift and be held: the held gains are the last good ones
        assert "ok" in set(ds["og_status"].values), (mag, ds["og_status"].values, ds["r0_fit"].values)
        g, w = ds["optical_gains"].values[-1], ds["weights"].values[-1]
        # i: the loop compensates with the recorded gains
        np.testing.assert_allclose(system.optical_gains, g)
        # ii + iii: the weights are the noise-optimal ones of the compensated noise, sigma^2 / g^2
        sensor = system.sensor
        i0 = sensor.reference_frames[:, sensor.signal.valid]
        photons = ds["photons"].values[-50:].mean(axis=0)  # the last update period
        expected = optimal_weights(propagated_noise_variance(system.reconstructor, i0, photons, g))
        np.testing.assert_allclose(w, expected, rtol=1e-6)
        raw = optimal_weights(propagated_noise_variance(system.reconstructor, i0, photons))
        assert not np.allclose(w, raw, rtol=0.02)  # the gains enter the weights
        assert not np.allclose(w, 0.25, rtol=0.05)  # the weights follow the noise
        np.testing.assert_allclose(w.sum(axis=0), 1.0)
    # iv: the optimised modal gains drop with the magnitude (more noise), most at high orders
    bright, faint = (steps[m][1].telemetry["loop_gains"].values[-1] for m in (8.0, 12.0))
    assert faint.mean() < bright.mean() - 0.05
    assert faint[30:].mean() < faint[:10].mean()


def _late_rms(result, start_s: float = 0.5) -> float:
    """Residual rms [nm] after ``start_s``: step iv first acts at 0.4 s, when the 200-frame
    pseudo-open-loop buffer is full, so earlier frames run at the initial gain in every run."""
    ds = result.telemetry
    keep = ds["time"].values >= start_s
    return float(np.sqrt(np.mean(ds["residual_rms_nm"].values[keep] ** 2)))


@pytest.mark.slow
@pytest.mark.parametrize("magnitude", [8.0, 13.0])
def test_optimised_modal_gains_against_a_scan_of_single_gains(magnitude):
    """Item 3 (paper Sec. 5.6 step iv): at a faint magnitude (H = 13) the optimised modal gains
    beat the best of five single gains; at a bright one (H = 8) they are within 2% of it
    (residual rms once step iv acts, same turbulence and noise in every run).

    The compensation is the LUT's at the configured r0 in every run, so the six runs differ only
    in their modal gains: with TLS-tracked gains each run is compensated with its own, noisy
    r0 fits (4.0-13.6 cm at H = 13), which decides the comparison instead of step iv
    (docs/modal-gains.md, "Step iv at a faint magnitude"). Measured there (benchmarks/
    og_noisy_loop.py --scan-only): H = 13 optimised 235.0 nm against 236.5 nm for the best
    single gain 0.4; H = 8 190.4 nm against 196.2 nm (0.5)."""
    system = build(noisy(magnitude, **{"optical_gain.compensation": True, "optical_gain.source": "lut",
                                       "optical_gain.tracking": False}))
    scan = {}
    for gain in (0.1, 0.2, 0.3, 0.4, 0.5):
        system.reset(**{"control.gain": gain, "control.optimise_gains": False})
        scan[gain] = _late_rms(run(system))
    system.reset(**{"control.gain": 0.4, "control.optimise_gains": True})
    optimised = _late_rms(run(system))
    best = min(scan.values())
    if magnitude > 10:
        assert optimised < best, (optimised, scan)
    else:
        assert optimised <= 1.02 * best, (optimised, scan)
