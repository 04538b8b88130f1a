"""Bad-input corpus: configs, CLI arguments and files that a new user got wrong (issue #11, part 4).

Every case must give exit status 2, exactly one line on stderr that names the field, flag or
file and the allowed range or type, no traceback, and no output file. The memory cases run
with ``POLYPWFS_MEMORY_LIMIT=16GiB`` so that they are refused on any machine, whatever its RAM.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from polypwfs.cli import _register_all, app

_register_all()
runner = CliRunner()

# --------------------------------------------------------------------------- configurations
# (name, YAML text, fragments that the one line must contain)
CONFIGS = [
    ("frame rate in km", "preset: demo\ncontrol: {frame_rate: 5 km}\n", ["control.frame_rate", "length", "frequency [Hz]"]),
    ("r0 in Hz", "preset: demo\natmosphere: {r0: 1e10 Hz}\n", ["atmosphere.r0", "frequency", "length [m]"]),
    ("L0 in seconds", "preset: demo\natmosphere: {L0: 25 s}\n", ["atmosphere.L0", "time", "length [m]"]),
    ("wavelength as a frequency", "preset: demo\nrun: {metric_wavelength: 136 THz}\n", ["run.metric_wavelength", "length [m]"]),
    ("wind speed in kg", "preset: demo\natmosphere: {profile: single, single_layer_wind_speed: 10 kg, mean_wind_speed: null}\n",
     ["atmosphere.single_layer_wind_speed", "mass", "m/s"]),
    ("dimensionless gain in metres", "preset: demo\ncontrol: {gain: 3 m}\n", ["control.gain", "length", "dimensionless"]),
    ("modulation with angle units", "preset: demo\npyramid: {modulation: 3 arcsec}\n", ["pyramid.modulation", "angle", "dimensionless"]),
    ("NaN gain", "preset: demo\ncontrol: {gain: .nan}\n", ["control.gain", "finite"]),
    ("infinite diameter", "preset: demo\ntelescope: {diameter: .inf}\n", ["telescope.diameter", "finite"]),
    ("unknown spectral type", "preset: demo\nsource: {spectral_type: X9V}\n", ["source.spectral_type", "X9V", "G2V"]),
    ("unknown magnitude band", "preset: demo\nsource: {magnitude_band: Q}\n", ["source.magnitude_band", "'Q'", "V, R, I"]),
    ("empty file", "", ["has no 'preset:' key", "demo, keck2-limiting-magnitude, keck2-paper", "preset: none"]),
    ("partial file without preset", "telescope: {diameter: 8 m}\n", ["has no 'preset:' key", "preset: none"]),
    ("unknown preset", "preset: keck3\n", ["preset: unknown preset 'keck3'", "demo, keck2-limiting-magnitude, keck2-paper"]),
    ("not a mapping", "- 1\n- 2\n", ["must be a YAML mapping", "list"]),
    ("invalid YAML", "preset: demo\na: [1, 2\n", ["not valid YAML", "line 3"]),
    ("misspelt field", "preset: demo\ntelescope: {diamter: 8 m}\n", ["telescope.diamter: unknown field", "allowed: diameter"]),
    ("misspelt section", "preset: demo\ntelescop: {diameter: 8 m}\n", ["telescop: unknown field", "allowed:", "telescope"]),
    ("bad literal", "preset: demo\ntelescope: {pupil: hex}\n", ["telescope.pupil", "'circular' or 'keck'"]),
    ("out of range", "preset: demo\natmosphere: {r0: 3 m}\n", ["atmosphere.r0", "less than or equal to 2"]),
    ("bands with a colour case", "preset: demo\npyramid: {bands: [Z], colour_case: 3}\n",
     ["pyramid.bands", "colour_case is null", "colour_case is 3"]),
    ("duplicate band", "preset: demo\npyramid: {bands: [Z, Z]}\n", ["pyramid.bands: duplicate band Z"]),
    ("wind set twice", "preset: demo\natmosphere: {profile: single, single_layer_wind_speed: 10 m/s, mean_wind_speed: 11 m/s}\n",
     ["atmosphere.mean_wind_speed", "single_layer_wind_speed", "give one of them"]),
    ("layers without custom profile", "preset: demo\natmosphere: {layers: [{fraction: 1, wind_speed: 5}]}\n",
     ["atmosphere.layers", "profile is 'custom'"]),
    ("MKID parameter on an ideal detector", "preset: demo\ndetector: {kind: ideal, energy_resolution: 10}\n",
     ["detector.energy_resolution", "kind is 'mkid'", "'ideal'"]),
    ("OG window longer than the run", "preset: demo\noptical_gain: {window: 5 s}\n",
     ["optical_gain.window", "longer than the run", "run.duration = 1 s"]),
    ("OG update longer than the run", "preset: demo\noptical_gain: {update_period: 2 s}\n", ["optical_gain.update_period", "run.duration"]),
    ("tracking with one band", "preset: demo\npyramid: {bands: [H]}\n", ["optical_gain.tracking", "at least 2"]),
    ("reference band not simulated", "preset: demo\noptical_gain: {reference_band: K}\n", ["optical_gain.reference_band", "Z, Y, J, H"]),
    ("resolution not a multiple", "preset: demo\ntelescope: {resolution: 90}\n", ["telescope.resolution", "multiple of pyramid.n_pixels"]),
    ("resolution that exhausts memory", "preset: keck2-paper\ntelescope: {resolution: 2048}\npyramid: {n_pixels: 64}\n",
     ["telescope.resolution", "GiB", "available"]),
    ("telemetry that exhausts memory", "preset: demo\ncontrol: {frame_rate: 100 kHz}\nrun: {duration: 3600 s}\n",
     ["run.duration", "telemetry", "available"]),
]


@pytest.fixture()
def memory_limit(monkeypatch):
    monkeypatch.setenv("POLYPWFS_MEMORY_LIMIT", "16GiB")


def _check_one_line(result, fragments):
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    err = result.stderr.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: ")
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in err, (fragment, err)


def _files_under(path):
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.exists() else []


@pytest.mark.parametrize("name,text,fragments", CONFIGS, ids=[c[0] for c in CONFIGS])
def test_bad_config(tmp_path, memory_limit, name, text, fragments):
    cfg = tmp_path / "config.yaml"
    cfg.write_text(text)
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(cfg), "--out", str(out)])
    _check_one_line(result, fragments)
    assert not out.exists()


def test_binary_config(tmp_path):
    cfg = tmp_path / "config.yaml"
    cfg.write_bytes(bytes(range(256)) * 8)
    result = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "out")])
    _check_one_line(result, ["config.yaml", "not a text YAML file"])
    assert not (tmp_path / "out").exists()


def test_directory_as_config(tmp_path):
    result = runner.invoke(app, ["run", str(tmp_path), "--out", str(tmp_path / "out")])
    _check_one_line(result, [str(tmp_path), "is a directory", "preset name"])


def test_explicit_wind_is_never_rescaled_by_the_preset(tmp_path):
    """The preset's mean_wind_speed (11 m/s) must not rescale a single layer the file sets to 10 m/s."""
    from polypwfs.atmosphere.profiles import layers_from_config
    from polypwfs.config import load_config

    cfg = tmp_path / "c.yaml"
    cfg.write_text("preset: demo\natmosphere: {profile: single, single_layer_wind_speed: 10 m/s}\n")
    atm = load_config(cfg).atmosphere
    assert [layer.wind_speed_m_s for layer in layers_from_config(atm)] == [10.0]
    # without an explicit speed the preset's mean applies to the default single layer
    cfg.write_text("preset: demo\natmosphere: {profile: single}\n")
    assert [layer.wind_speed_m_s for layer in layers_from_config(load_config(cfg).atmosphere)] == [11.0]
    # a colour case set in the file replaces the preset's bands instead of contradicting them
    cfg.write_text("preset: demo\npyramid: {colour_case: 3}\n")
    assert load_config(cfg).pyramid.colour_case == 3
    # "preset: none" is the explicit choice of the documented defaults (a 10 m telescope)
    cfg.write_text("preset: none\natmosphere: {r0: 12 cm}\n")
    loaded = load_config(cfg)
    assert loaded.telescope.diameter == 10.0 and loaded.atmosphere.r0 == pytest.approx(0.12)


# --------------------------------------------------------------------------- CLI arguments
ARGS = [
    ("missing argument", ["run"], ["Missing argument 'config'", "polypwfs run --help"]),
    ("missing argument of a sub-command", ["mkid", "bin"], ["polypwfs mkid bin", "Missing argument"]),
    ("unknown option", ["run", "demo", "--frobnicate"], ["No such option", "--frobnicate"]),
    ("unknown command", ["simulate-everything"], ["No such command", "simulate-everything"]),
    ("bad option type", ["bands", "--resolution", "abc"], ["Invalid value for '--resolution'", "valid number"]),
    ("run --out in /proc", ["run", "demo", "--out", "/proc/polypwfs-x"], ["--out", "/proc/polypwfs-x", "cannot be created"]),
    ("run --out is a file", ["run", "demo", "--out", "{file}"], ["--out", "not a folder"]),
    ("demo --out in /proc", ["demo", "--out", "/proc/polypwfs-x"], ["--out", "/proc/polypwfs-x"]),
    ("demo unknown preset", ["demo", "--preset", "nope", "--out", "{tmp}/o"], ["--preset: unknown preset 'nope'"]),
    ("og-lut r0 grid that exhausts memory", ["og-lut", "demo", "--r0", "5:30:100000000cm", "--out", "{tmp}/lut.nc"],
     ["--r0", "GiB", "available"]),
    ("og-lut r0 in Hz", ["og-lut", "demo", "--r0", "5:30:26Hz", "--out", "{tmp}/lut.nc"], ["--r0", "frequency", "length [m]"]),
    ("og-lut r0 decreasing", ["og-lut", "demo", "--r0", "30:5:26cm", "--out", "{tmp}/lut.nc"], ["--r0", "increasing"]),
    ("og-lut r0 not a range", ["og-lut", "demo", "--r0", "8cm", "--out", "{tmp}/lut.nc"], ["--r0", "start:stop:num"]),
    ("og-lut --out not NetCDF", ["og-lut", "demo", "--out", "{tmp}/lut.txt"], ["--out", ".nc"]),
    ("og-lut --out in /proc", ["og-lut", "demo", "--out", "/proc/polypwfs-x/lut.nc"], ["--out", "/proc/polypwfs-x"]),
    ("og-lut bad correction", ["og-lut", "demo", "--correction", "zonal", "--out", "{tmp}/lut.nc"], ["--correction", "'modes' or 'dm'"]),
    ("bands negative resolution", ["bands", "--resolution", "-3"], ["--resolution", "> 0"]),
    ("bands --from in kg", ["bands", "--resolution", "19", "--from", "800kg"], ["--from", "mass", "length [m]"]),
    ("bands reversed range", ["bands", "--resolution", "19", "--from", "1800nm", "--to", "800nm"], ["--from", "start < end"]),
    ("photometry zero pixels", ["photometry", "--type", "G2V", "--mag", "10", "--pixels", "0"], ["--pixels"]),
    ("photometry duplicate band", ["photometry", "--type", "G2V", "--mag", "10", "--bands", "Z,Z"], ["--bands: duplicate band Z"]),
    ("photometry bands and case", ["photometry", "--type", "G2V", "--mag", "10", "--bands", "Z", "--colour-case", "3"],
     ["--bands", "--colour-case 3"]),
    ("photometry unknown type", ["photometry", "--type", "X9V", "--mag", "10"], ["--type", "X9V"]),
    ("track bad method", ["track", "{tel}", "--method", "ols"], ["--method", "'lsq' or 'tls'"]),
    ("track window in kg", ["track", "{tel}", "--window", "5 kg"], ["--window", "mass", "time [s]"]),
    ("track window too short", ["track", "{tel}", "--window", "2ms"], ["--window", "allowed 8 to 40"]),
    ("study --partial with no case", ["study", "og_curves", "--out", "{tmp}/o", "--partial"],
     ["--partial", "no finished case of og_curves", "/o/cases"]),
    ("study --partial of a function study", ["study", "star_colour", "--out", "{tmp}/o", "--partial"],
     ["--partial", "star_colour is not a sweep"]),
    ("study --partial with workers", ["study", "og_curves", "--out", "{tmp}/o", "--partial", "--workers", "2"],
     ["--partial runs no case"]),
]


def _telemetry(path, c_band, frame_rate=500.0):
    n_time, n_band, n_mode = c_band.shape
    ds = xr.Dataset(
        {"c_band": (("time", "band", "mode"), c_band)},
        coords={
            "time": np.arange(n_time) / frame_rate,
            "band": ["J", "H"][:n_band],
            "wavelength": ("band", [1.25e-6, 1.65e-6][:n_band]),
            "mode": np.arange(n_mode),
        },
        attrs={"frame_rate": frame_rate},
    )
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _good_c_band(n_time=40, n_mode=6, seed=1):
    # J sees the turbulence with an optical gain of 0.8 relative to H: ratios of 0.8
    rng = np.random.default_rng(seed)
    h = rng.standard_normal((n_time, n_mode)) * 1e-7
    return np.stack([0.8 * h, h], axis=1)


@pytest.mark.parametrize("name,args,fragments", ARGS, ids=[a[0] for a in ARGS])
def test_bad_arguments(tmp_path, memory_limit, name, args, fragments):
    tel = _telemetry(tmp_path / "tel.nc", _good_c_band())
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    before = _files_under(tmp_path)
    args = [a.format(tmp=tmp_path, tel=tel, file=a_file) for a in args]
    result = runner.invoke(app, args)
    _check_one_line(result, fragments)
    assert _files_under(tmp_path) == before


# --------------------------------------------------------------------------- files
def test_track_refuses_nan_only_and_short_telemetry(tmp_path):
    nan = _telemetry(tmp_path / "nan.nc", np.full((40, 2, 6), np.nan))
    _check_one_line(runner.invoke(app, ["track", str(nan)]), [str(nan), "0 of 40 frames", "at least 8"])
    short = _telemetry(tmp_path / "short.nc", _good_c_band(n_time=3))
    result = runner.invoke(app, ["track", str(short), "--json"])
    _check_one_line(result, [str(short), "3 of 3 frames", "at least 8"])
    assert "nan" not in result.stdout.lower()


def test_track_refuses_a_file_that_is_not_a_lut(tmp_path):
    tel = _telemetry(tmp_path / "tel.nc", _good_c_band())
    _check_one_line(runner.invoke(app, ["track", str(tel), "--lut", str(tel)]), ["--lut", "tel.nc", "not an optical-gain look-up table"])
    text = tmp_path / "lut.nc"
    text.write_text("not a NetCDF file")
    _check_one_line(runner.invoke(app, ["track", str(tel), "--lut", str(text)]), ["--lut", "lut.nc", "not a readable NetCDF"])
    _check_one_line(runner.invoke(app, ["track", str(tel), "--lut", str(tmp_path)]), ["--lut", "is a folder"])


def test_track_refuses_unreadable_telemetry(tmp_path):
    text = tmp_path / "tel.nc"
    text.write_text("not a NetCDF file")
    _check_one_line(runner.invoke(app, ["track", str(text)]), ["tel.nc", "not a readable NetCDF"])
    _check_one_line(runner.invoke(app, ["track", str(tmp_path / "missing.nc")]), ["missing.nc", "file not found"])


def test_track_on_good_telemetry_gives_the_injected_ratio(tmp_path):
    """The corpus' telemetry is valid: the same file without the defect tracks the 0.8 it was made with."""
    import json

    tel = _telemetry(tmp_path / "tel.nc", _good_c_band())
    result = runner.invoke(app, ["track", str(tel), "--json"])
    assert result.exit_code == 0, result.output
    ratios = json.loads(result.stdout)["ratios"]["J"]
    assert np.allclose([r for r in ratios if r is not None], 0.8, rtol=1e-6)  # noise-free: exactly the 0.8 injected


def test_console_script_one_line_and_exit_2(tmp_path):
    """The installed entry point (standalone click, real sys.exit) behaves as the in-process runner."""
    code = "import sys; from polypwfs.cli import main; sys.argv = ['polypwfs'] + sys.argv[1:]; main()"
    for args, fragment in ((["run"], "Missing argument"), (["run", str(tmp_path)], "is a directory"),
                           (["bands", "--resolution", "x"], "--resolution")):
        proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=os.environ)
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and fragment in proc.stderr, proc.stderr
