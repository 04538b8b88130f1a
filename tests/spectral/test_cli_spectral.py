"""``polypwfs bands`` and ``polypwfs photometry``: outputs against the paper, errors exit with code 2."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from polypwfs.cli import spectral

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer(pretty_exceptions_enable=False)
    spectral.register(app)
    return app


def _run(app, *args):
    return CliRunner().invoke(app, list(args))


def test_bands_json_reproduces_case1(app):
    result = _run(app, "bands", "--resolution", "19", "--from", "800nm", "--to", "1800nm", "--json")
    assert result.exit_code == 0, result.output
    bands = json.loads(result.stdout)
    assert [set(b) for b in bands] == [{"name", "centre_m", "start_m", "end_m"}] * 6
    lines = [l for l in (DATA / "case1_bands.csv").read_text().splitlines() if l and not l.startswith("#")]
    paper = list(csv.DictReader(lines))
    for ours, row in zip(bands, paper):
        assert ours["start_m"] == pytest.approx(float(row["start_nm"]) * 1e-9, rel=0.015)
        assert ours["end_m"] == pytest.approx(float(row["end_nm"]) * 1e-9, rel=0.015)


def test_bands_table(app):
    result = _run(app, "bands", "--resolution", "19", "--from", "0.8 um", "--to", "1.8um")
    assert result.exit_code == 0, result.output
    assert "B6" in result.stdout and "1765.8" in result.stdout and "841.1" in result.stdout


def test_bands_fano_option_gives_more_bands(app):
    result = _run(app, "bands", "--resolution", "19", "--alpha", "0.5", "--json")
    assert result.exit_code == 0, result.output
    assert len(json.loads(result.stdout)) == 9


def test_photometry_json_h1_ratio(app):
    result = _run(
        app, "photometry", "--type", "G2V", "--mag", "10", "--mag-band", "V", "--bands", "Z,Y,J,H",
        "--throughput", "0.25", "--subaperture", "0.2m", "--json",
    )
    assert result.exit_code == 0, result.output
    flux = json.loads(result.stdout)["bands"]
    assert list(flux) == ["Z", "Y", "J", "H"]
    assert sum(flux.values()) / flux["H"] == pytest.approx(3.19, rel=0.01)  # physics_checks.md
    # G2V, V = 10, H band: ~11 photons/subaperture/ms with 20 cm subapertures and throughput 0.25
    assert flux["H"] / 1e3 == pytest.approx(11.2, rel=0.02)


def test_photometry_table_and_groups(app):
    result = _run(app, "photometry", "--type", "K0V", "--mag", "10", "--colour-case", "3")
    assert result.exit_code == 0, result.output
    assert "Z+Y" in result.stdout and "J+H" in result.stdout and "total" in result.stdout
    one = json.loads(_run(app, "photometry", "--type", "K0V", "--mag", "10", "--bands", "Z,Y", "--json").stdout)
    group = json.loads(_run(app, "photometry", "--type", "K0V", "--mag", "10", "--bands", "Z+Y", "--json").stdout)
    assert group["bands"]["Z+Y"] == pytest.approx(one["bands"]["Z"] + one["bands"]["Y"], rel=1e-12)


@pytest.mark.parametrize(
    "args, message",
    [
        (["photometry", "--type", "X9V", "--mag", "10"], "--type: unknown spectral type 'X9V'"),
        (["photometry", "--type", "G2V", "--mag", "10", "--throughput", "-0.1"], "--throughput: must be in (0, 1], got -0.1"),
        (["photometry", "--type", "G2V", "--mag", "10", "--subaperture", "-2m"], "--subaperture: must be > 0 m"),
        (["photometry", "--type", "G2V", "--mag", "10", "--bands", "Q"], "unknown band 'Q'"),
        (["photometry", "--type", "G2V", "--mag", "10", "--colour-case", "7"], "--colour-case"),
        (["bands", "--resolution", "19", "--from", "1800nm", "--to", "800nm"], "--from: must satisfy 0 < start < end"),
        (["bands", "--resolution", "-3"], "--resolution: energy resolution must be > 0"),
        (["bands", "--resolution", "19", "--from", "800kg"], "--from: '800kg' is a mass; expected a length [m]"),
    ],
)
def test_bad_input_one_line_exit_2(app, args, message):
    result = _run(app, *args)
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    err = result.stderr.strip()
    assert message in err and len(err.splitlines()) == 1


def test_main_app_has_the_commands():
    from polypwfs.cli import app as main_app, _register_all

    names = {c.name for c in main_app.registered_commands}
    if "bands" not in names:
        _register_all()
        names = {c.name for c in main_app.registered_commands}
    assert {"bands", "photometry"} <= names
