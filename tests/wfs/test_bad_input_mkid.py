"""Bad input to ``polypwfs mkid bin`` and ``mkid simulate``: exit code 2, one line naming the flag or
the file, refused before any work, and nothing written (issue #11, part 4)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from polypwfs.cli import mkid as mkid_cli
from polypwfs.wfs.mkid import CountRateWarning
from polypwfs.wfs.photons import BeamMap, PhotonList, write_photon_table


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer(pretty_exceptions_enable=False)
    mkid_cli.register(app)

    @app.callback()
    def _root() -> None:
        pass

    @app.command("warn-twice")
    def _warn_twice() -> None:  # what the detector does when a pixel passes the count-rate cap
        with mkid_cli.one_line_warnings():
            for _ in range(2):
                warnings.warn("pixel (3, 4) asks for 9000 counts/s,\n above the 5000 cap: use an ND filter",
                              CountRateWarning)

    return app


@pytest.fixture()
def photons(tmp_path):
    rng = np.random.default_rng(1)
    bm = BeamMap.regular((4, 5))
    n = 2000
    ph = PhotonList(rng.choice(bm.pixel_resid, n), rng.integers(0, 100_000, n), rng.uniform(800, 1800, n),
                    np.ones(n), bm, 1.6e9, 0.1).sorted()  # 0.1 s of data
    folder = tmp_path / "in"
    folder.mkdir()
    return write_photon_table(folder / "obs.h5", ph)


@pytest.fixture()
def config(tmp_path):
    path = tmp_path / "in" / "star.yaml"
    path.parent.mkdir(exist_ok=True)
    path.write_text("preset: demo\nsource: {spectral_type: G2V, magnitude: 8, magnitude_band: H}\n")
    return path


def _one_line_error(app, args, *, names: str, tmp_path, out=None):
    before = sorted(p.name for p in tmp_path.rglob("*"))
    result = CliRunner().invoke(app, [str(a) for a in args])
    text = result.output.strip()
    assert result.exit_code == 2, result.output
    assert len(text.splitlines()) == 1 and "Traceback" not in text, text
    assert text.startswith("error: ") and names in text, text
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # no partial output
    return text


BIN_CASES = {
    # 1e9 frames/s over 0.1 s: 1e8 frames x 5 band slots x 22 pixel slots x 4 B, twice = 83 GiB
    # (on a MEC array, 20,442 pixel slots, the same request is the 4 TiB of the issue)
    "frame rate beyond memory": (["--frame-rate", "1e9"], "--frame-rate 1e+09:", "available"),
    "no complete frame": (["--frame-rate", "0.001"], "--frame-rate 0.001:", "no complete frame in the 0.1 s"),
    "negative frame rate": (["--frame-rate", "-5"], "--frame-rate -5:", "positive"),
    "zero photons per frame": (["--snr-photons", "0"], "--snr-photons 0:", ">= 1"),
    "photons per frame beyond the file": (["--snr-photons", "10000000"], "--snr-photons 10000000:", "fewer than"),
    "unknown flag": (["--frame-rate", "100", "--exclude-flags", "pixcal.warm"], "--exclude-flags 'pixcal.warm':",
                     "unknown flag"),
    "both flag options": (["--frame-rate", "100", "--exclude-flags", "none", "--include-flagged"],
                          "--exclude-flags or --include-flagged", "not both"),
    "unknown band": (["--frame-rate", "100", "--bands", "Z,Q"], "--bands 'Z,Q':", "unknown band"),
}


@pytest.mark.parametrize("case", list(BIN_CASES))
def test_mkid_bin_refuses_bad_options(app, photons, tmp_path, case):
    args, flag, problem = BIN_CASES[case]
    text = _one_line_error(app, ["mkid", "bin", photons, *args, "--out", tmp_path / "f.nc"],
                           names=flag, tmp_path=tmp_path)
    assert problem in text
    assert "frame_rate" not in text and "snr_photons" not in text  # the flag typed, not internal names


def test_mkid_bin_memory_estimate_names_need_and_available(app, photons, tmp_path):
    text = _one_line_error(app, ["mkid", "bin", photons, "--frame-rate", "1e9", "--out", tmp_path / "f.nc"],
                           names="--frame-rate", tmp_path=tmp_path)
    # binning_memory: 2 x (20 + 2) x (1e8 + 1) x (4 + 1) x 4 B + 16 B x (1e8 + 1) = 89.6e9 B = 83.4 GiB
    assert "100,000,000 frames of 4 bands x 20 pixels, which need 83.4 GiB of memory" in text
    assert "available" in text


@pytest.mark.parametrize("where", ["directory", "missing folder", "unwritable"])
def test_mkid_bin_blames_the_output_not_the_photon_file(app, photons, tmp_path, where):
    out = {"directory": tmp_path, "missing folder": tmp_path / "nope" / "f.nc",
           "unwritable": "/proc/polypwfs/f.nc"}[where]
    text = _one_line_error(app, ["mkid", "bin", photons, "--frame-rate", "100", "--out", out],
                           names=f"--out {out}", tmp_path=tmp_path)
    assert str(photons) not in text


@pytest.mark.parametrize("what", ["directory", "not HDF5", "missing"])
def test_mkid_bin_bad_photon_file_one_line(app, tmp_path, what):
    path = {"directory": tmp_path, "not HDF5": tmp_path / "junk.h5", "missing": tmp_path / "none.h5"}[what]
    if what == "not HDF5":
        path.write_bytes(b"\x89HDF garbage" * 100)
    text = _one_line_error(app, ["mkid", "bin", path, "--frame-rate", "100", "--out", tmp_path / "f.nc"],
                           names=str(path), tmp_path=tmp_path)
    assert "HDF5-DIAG" not in text and "H5F" not in text  # no HDF5 internals


def _no_build(*_a, **_k):
    raise AssertionError("the simulation started before the input was checked")


@pytest.mark.parametrize("args, flag, problem", [
    (["--seconds", "1e6"], "--seconds 1e+06:", "uint32 microsecond clock"),
    (["--seconds", "-1"], "--seconds -1:", "positive"),
    (["--seconds", "4000"], "--seconds 4000:", "available"),  # 2e6 frames of telemetry vs 1 GiB
    (["--out", "/proc/polypwfs/p.h5"], "--out /proc/polypwfs/p.h5:", "directory"),
    (["--out", "/proc/p.h5"], "--out /proc/p.h5:", "cannot write"),
    (["--out", "."], "--out .:", "is a directory"),
])
def test_mkid_simulate_checks_before_any_work(app, config, tmp_path, monkeypatch, args, flag, problem):
    import polypwfs.simulation.loop as loop

    monkeypatch.setattr(loop, "build", _no_build)
    monkeypatch.setattr(mkid_cli, "available_memory", lambda: 1 << 30)
    text = _one_line_error(app, ["mkid", "simulate", config, *args], names=flag, tmp_path=tmp_path)
    assert problem in text


def test_count_rate_warning_is_one_clean_line(app):
    result = CliRunner().invoke(app, ["warn-twice"])
    assert result.exit_code == 0
    lines = result.output.strip().splitlines()
    assert lines == ["warning: pixel (3, 4) asks for 9000 counts/s, above the 5000 cap: use an ND filter"]


def test_mkid_simulate_prints_the_count_rate_warning_as_one_line(app, config, monkeypatch):
    # the warning comes from the detector during build (calibration) or the loop: stand in a
    # build that warns as the detector does, twice, and stops the command there
    import polypwfs.simulation.loop as loop

    def warning_build(cfg):
        for _ in range(2):
            warnings.warn(CountRateWarning("MKID count rate up to 5.4e+03 counts/pixel/s exceeds the cap"),
                          stacklevel=2)
        raise typer.Exit(code=0)

    monkeypatch.setattr(loop, "build", warning_build)
    result = CliRunner().invoke(app, ["mkid", "simulate", str(config), "--seconds", "0.01",
                                      "--out", str(config.with_name("p.h5"))])
    assert result.exit_code == 0, result.output
    assert result.output.strip().splitlines() == [
        "warning: MKID count rate up to 5.4e+03 counts/pixel/s exceeds the cap"]
