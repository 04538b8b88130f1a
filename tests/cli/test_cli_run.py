"""Command line: run, track, mkid simulate, study; bad input gives one line and exit code 2."""

import json

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from polypwfs.cli import _register_all, app
from polypwfs.config import load_config
from polypwfs.optical_gain.lut import build_lut
from polypwfs.optical_gain.tracking import lut_ratios
from polypwfs.simulation.budget import expected_residual
from polypwfs.simulation.loop import build

_register_all()
runner = CliRunner()

BASE = """
preset: demo
telescope: {diameter: 4 m, resolution: 40}
pyramid: {n_pixels: 10, bands: [J, H]}
dm: {n_actuators: 11, n_modes: 30}
run: {duration: 0.1 s, settle_time: 0.02 s}
optical_gain: {tracking: false, compensation: false}
"""
# noise-free (the demo preset has photon noise through the MKID): the error budget holds
SMALL = BASE + "source: {magnitude: null}\ndetector: {kind: ideal}\n"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run")
    cfg = folder / "small.yaml"
    cfg.write_text(SMALL)
    result = runner.invoke(app, ["run", str(cfg), "--out", str(folder / "out")])
    assert result.exit_code == 0, result.output
    return folder


def test_run_writes_telemetry_summary_and_report(small_run):
    out = small_run / "out"
    summary = json.loads((out / "summary.json").read_text())
    ds = xr.load_dataset(out / "telemetry.nc", engine="h5netcdf")
    assert summary["frames"] == ds.sizes["time"] == 50
    # the fitting + servo-lag budget of the same system (docs/simulation.md; fit 230 nm, servo
    # 67 nm, total 240 nm, SR_K 0.626). 40 settled frames sample only 0.9 m of frozen flow, so
    # the residual of one run scatters about the budget: seeds 7, 8, 9 measured -0.7%, +6.6%,
    # +18% (238, 255, 284 nm). Allowed: 0.8 to 1.2 x the budget's rms, and the Strehl that goes
    # with it; an open or diverging loop (> 1000 nm) or a loop without a servo lag fails.
    budget = expected_residual(build(load_config(small_run / "small.yaml")))
    assert 0.8 * budget["total_nm"] < summary["residual_rms_nm"] < 1.2 * budget["total_nm"]
    k2 = (2 * np.pi / 2.2e-6) ** 2 * (budget["total_nm"] * 1e-9) ** 2  # Marechal exponent at K
    assert np.exp(-(1.2**2) * k2) < summary["strehl_k"] < np.exp(-(0.8**2) * k2)
    assert list(ds["band"].values) == ["J", "H"]
    assert (out / "report.html").exists()


def test_track_on_recorded_telemetry(small_run, tmp_path):
    tel = small_run / "out" / "telemetry.nc"
    result = runner.invoke(app, ["track", str(tel), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["method"] == "lsq" and data["frames_used"] == 50 and data["frames_skipped"] == 0
    assert data["ratios"]["H"][0] == pytest.approx(1.0)
    # J/H at radial order 2 against the optical-gain look-up table of the same system at the true
    # r0 = 8 cm (convolutional model, fitting-error PSF): LUT 1.075; the 50-frame LSQ estimate
    # measured 0.953, 0.986, 0.944 for seeds 7, 8, 9 (the LUT leaves out the servo-lag residual
    # and this 10 px pupil image is coarse): within 15% of the LUT
    cfg = load_config(small_run / "small.yaml")
    lut = build_lut(cfg, [cfg.atmosphere.r0])
    expected = lut_ratios(lut["optical_gain"].values[0])[0, 2]
    assert data["ratios"]["J"][2] == pytest.approx(expected, rel=0.15)
    # a real instrument's file with NaN frames and a dead band: skipped and counted, no crash
    ds = xr.load_dataset(tel, engine="h5netcdf")
    c = ds["c_band"].values.copy()
    c[::5] = np.nan
    ds["c_band"].values[:] = c
    ds = ds.drop_vars(["photons"])
    bad = tmp_path / "instrument.nc"
    ds.to_netcdf(bad, engine="h5netcdf")
    result = runner.invoke(app, ["track", str(bad), "--json"])
    data = json.loads(result.output)
    assert data["frames_skipped"] == 10 and data["frames_used"] == 40
    # TLS without noise information: the command says so and stops
    result = runner.invoke(app, ["track", str(bad), "--method", "tls"])
    assert result.exit_code == 2 and "noise_variance" in result.output


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["run", "missing.yaml"], "not found"),
        (["track", "missing.nc"], "file not found"),
        (["track", "{tel}", "--method", "ols"], "--method"),
        (["track", "{tel}", "--window", "5 kg"], "--window"),
        (["study", "nope"], "unknown study"),
    ],
)
def test_bad_input_one_line_exit_2(small_run, args, fragment):
    tel = str(small_run / "out" / "telemetry.nc")
    result = runner.invoke(app, [a.format(tel=tel) for a in args])
    assert result.exit_code == 2
    assert fragment in result.output
    assert "Traceback" not in result.output


def test_mkid_simulate_then_bin(tmp_path):
    cfg = tmp_path / "sim.yaml"
    cfg.write_text(BASE + "source: {spectral_type: K5V, magnitude: 9, magnitude_band: H}\ndetector: {kind: mkid, preset: mec}\n")
    h5 = tmp_path / "photons.h5"
    result = runner.invoke(app, ["mkid", "simulate", str(cfg), "--seconds", "0.02", "--out", str(h5)])
    assert result.exit_code == 0, result.output
    nc = tmp_path / "frames.nc"
    result = runner.invoke(app, ["mkid", "bin", str(h5), "--bands", "J,H", "--frame-rate", "500", "--out", str(nc)])
    assert result.exit_code == 0, result.output
    frames = xr.load_dataset(nc, engine="h5netcdf")
    assert frames.sizes["time"] == 10
    counts = frames[list(frames.data_vars)[0]].values
    assert counts.sum() > 1000  # a 9th-magnitude star over 20 ms
    noise_free = cfg.with_name("nf.yaml")
    noise_free.write_text(SMALL)
    result = runner.invoke(app, ["mkid", "simulate", str(noise_free), "--out", str(h5)])
    assert result.exit_code == 2 and "source.magnitude" in result.output
