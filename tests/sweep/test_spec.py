"""Sweep specs: one-line errors naming the key, case expansion, seeds from coordinates."""

import pytest
import yaml
from typer.testing import CliRunner

from polypwfs.sweep import SpecError, expand_cases, load_spec
from polypwfs.sweep.spec import case_seed


@pytest.mark.parametrize(
    "spec, start",
    [
        ({"grids": {}}, "grids: unknown key"),
        ({"hooks": {"og_trackin": True}}, "hooks.og_trackin: unknown key"),
        ({"grid": {"atmosphere.r0": []}}, "grid.atmosphere.r0: empty axis"),
        ({"zip": {"atmosphere.r0": [0.1, 0.2], "control.gain": [0.3]}}, "zip: axes must have equal lengths"),
        ({"base": "keck3"}, "base: unknown preset 'keck3'"),
        ({"grid": {"atmosphere.r00": [0.1]}}, "case atmosphere.r00=0.1: atmosphere.r00: unknown configuration field"),
        ({"grid": {"atmosphere.r0": ["8 cm", "3 m"]}}, "case atmosphere.r0=3 m: atmosphere.r0"),
        ({"set": {"control.gain": 0.3}, "grid": {"control.gain": [0.2]}}, "set.control.gain: also a sweep axis"),
        ({"repeats": 0}, "repeats:"),
    ],
)
def test_spec_errors_are_one_line_naming_the_key(spec, start):
    with pytest.raises(SpecError) as err:
        expand_cases(*load_spec(spec))
    message = str(err.value)
    assert message.startswith(start), message
    assert "\n" not in message


def test_cli_spec_error_exits_2_with_one_line(tmp_path):
    from polypwfs.cli import _register_all, app

    _register_all()
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"base": "demo", "zip": {"atmosphere.r0": [0.1], "control.gain": [0.2, 0.3]}}))
    res = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "zip: axes must have equal lengths" in lines[0]
    assert not (tmp_path / "out").exists()  # nothing done before the spec is valid


def test_cases_grid_zip_repeats_and_seeds(tiny_spec):
    spec = dict(tiny_spec, zip={"control.gain": [0.3, 0.4], "control.calibration_amplitude": ["10 nm", "20 nm"]}, repeats=2)
    cases = expand_cases(*load_spec(spec))
    assert len(cases) == 2 * 2 * 2 * 2  # grid 2 x 2, zip 2, repeats 2
    assert len({c.case_id for c in cases}) == len(cases)
    # units parsed into SI coordinates
    assert {c.si["atmosphere.r0"] for c in cases} == {0.08, 0.16}
    assert {c.si["control.calibration_amplitude"] for c in cases} == {1e-8, 2e-8}
    # the seed is a function of the coordinates only: reordering the axes does not change it
    swapped = dict(spec, grid={"atmosphere.r0": ["16 cm", "8 cm"], "pyramid.bands": [["J", "H"], ["H"]]})
    seeds = {c.case_id: c.config.seed for c in cases}
    assert {c.case_id: c.config.seed for c in expand_cases(*load_spec(swapped))} == seeds
    assert len(set(seeds.values())) == len(cases)  # independent realisations everywhere
    # same_turbulence: every axis shares the turbulence; repeat 0 is the spec's seed itself
    paired = expand_cases(*load_spec(dict(tiny_spec, same_turbulence=["pyramid.bands", "atmosphere.r0"], seed=11)))
    assert {c.config.seed for c in paired} == {11}
    assert case_seed(11, {"a": 1}, 0) != case_seed(11, {"a": 2}, 0) != case_seed(12, {"a": 2}, 0)


def test_hook_and_task_imported_before_any_work(tmp_path):
    from polypwfs.sweep.engine import check_spec

    for spec, start in (
        ({"hooks": {"step": "no_such_module:f"}}, "hooks.step: cannot import 'no_such_module:f'"),
        ({"task": "nonsense"}, "task: unknown task 'nonsense'"),
    ):
        with pytest.raises(SpecError, match="^" + start):
            check_spec(*load_spec(spec))


def test_study_help_lists_every_study_and_out_is_checked_first(tmp_path):
    from polypwfs.cli import _register_all, app
    from polypwfs.studies import list_studies

    _register_all()
    res = CliRunner().invoke(app, ["study", "--help"], terminal_width=200)
    assert res.exit_code == 0
    assert {"band_loops", "og_tracking", "og_band_edges"} <= set(list_studies())
    for name in list_studies():
        assert name in res.output
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x")
    res = CliRunner().invoke(app, ["study", "band_loops", "--size", "ci", "--out", str(not_a_folder)])
    assert res.exit_code == 2 and res.output.strip() == f"error: --out: {str(not_a_folder)!r} exists and is not a folder; give a writable folder"


def test_function_studies_registered_the_old_way_still_run(tmp_path, monkeypatch):
    import json

    import polypwfs.studies as studies
    from polypwfs.cli import _register_all, app

    calls = []

    def fake(out, *, size="full", progress=None):
        calls.append(size)
        progress("only", 1, 1)
        return {"answer": 42}

    catalogue = studies._catalogue()
    monkeypatch.setattr(studies, "_catalogue", lambda: dict(catalogue, fake=("band_loops", "a function study")))
    monkeypatch.setitem(studies.STUDIES, "fake", fake)
    _register_all()
    res = CliRunner().invoke(app, ["study", "fake", "--size", "ci", "--out", str(tmp_path / "o")])
    assert res.exit_code == 0 and calls == ["ci"]
    assert json.loads(res.stdout[res.stdout.index("{"):]) == {"answer": 42}
    res = CliRunner().invoke(app, ["study", "fake", "--workers", "2", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "is not a sweep" in res.output
