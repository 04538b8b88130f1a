"""``polypwfs reproduce`` on fake studies: resume, failure isolation, verdicts, the report.

The fake sweep study ``fake_sweep`` squares ``task.x`` on an in-process dask worker
(``reproduce_fake_tasks.square`` counts its calls); the fake function study ``fake_fn`` counts its calls
and can be made to raise. Claims ``H1`` (on ``fake_sweep``) and ``H2`` (on ``fake_fn``) are
registered with judges whose verdict follows from the headline numbers. ``fake_beyond`` stands
for a study beyond the paper: a function study whose goal ``fake_beyond/small`` is met when its
headline's ``error_nm`` is below 10. The real studies are not run here (tests/studies run each
at ci size; tests/reproduce/test_beyond.py judges the real goals on hand-made headlines).
"""

import json
import re
import sys
from pathlib import Path

import pytest
import xarray as xr
from typer.testing import CliRunner

import polypwfs.reproduce as rep
import polypwfs.studies as studies_pkg
from polypwfs.cli import _register_all, app
from polypwfs.studies import Study
from polypwfs.studies import claims as claims_mod
from polypwfs.studies.claims import Claim, Verdict
from polypwfs.studies.goals import BeyondStudy, Goal

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))  # fake_tasks, imported by the in-process dask worker
import reproduce_fake_tasks as fake_tasks  # noqa: E402

SPEC = {"name": "fake_sweep", "base": "demo", "task": "reproduce_fake_tasks:square", "grid": {"task.x": [1, 2, 3]}}


class FakeSweep(Study):
    def spec(self, size="full"):
        return json.loads(json.dumps(SPEC))


ANALYSED = []


def _analyse(results: xr.Dataset) -> dict:
    ANALYSED.append(1)
    return {"sum_y": float(results["y"].sum())}


class FakeFunction:
    def __init__(self, headline=None):
        self.calls = 0
        self.fail = False
        self.headline = headline or {"value": 2.0}

    def __call__(self, out, *, size="full", progress=None):
        self.calls += 1
        if self.fail:
            raise RuntimeError("fake_fn fails on purpose\nsecond line")
        Path(out).mkdir(parents=True, exist_ok=True)
        if progress:
            progress("only step", 1, 1)
        return {**self.headline, "size": size}


def _plot(results: xr.Dataset):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot(results["task_x"].values, results["y"].isel(repeat=0).values)
    return fig


def _judge_h1(h):  # 1 + 4 + 9 = 14: reproduced when the headline says so
    return Verdict("reproduced" if h["fake_sweep"]["sum_y"] == 14.0 else "not reproduced",
                   numbers={"sum_y": h["fake_sweep"]["sum_y"]})


def _judge_h2(h):
    return Verdict("partly", numbers={"value": h["fake_fn"]["value"]}, notes=["half of it"])


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as c:
        yield c


def _judge_small(h):
    e = h["fake_beyond"]["error_nm"]
    return Verdict("met" if e < 10.0 else "not met", numbers={"error_nm": e})


BEYOND_FN = FakeFunction({"error_nm": 4.0})


@pytest.fixture
def fake(monkeypatch):
    fn = FakeFunction()
    BEYOND_FN.calls, BEYOND_FN.headline, BEYOND_FN.fail = 0, {"error_nm": 4.0}, False
    registry = {"fake_sweep": FakeSweep("fake_sweep", _analyse, _plot), "fake_fn": fn, "fake_beyond": BEYOND_FN}
    monkeypatch.setattr(rep, "ORDER", ("fake_fn", "fake_sweep", "fake_missing"))
    monkeypatch.setattr(rep, "BEYOND", ("fake_beyond",))
    goals = {"fake_beyond/small": Goal("fake_beyond/small", "fake_beyond", "The error is small.", "issue #0, test",
                                       "met: error_nm < 10; otherwise not met", _judge_small)}
    described = {"fake_beyond": BeyondStudy("fake_beyond", "A fake study beyond the paper", "Item 0: measure the error.",
                                            lambda h: [("error of the fake", h["error_nm"], "nm")])}
    monkeypatch.setattr(rep, "_goals", lambda: (described, goals))
    monkeypatch.setattr(rep, "CLAIM_TITLES", {"H1": ("sum of squares", ("fake_sweep",)), "H2": ("two", ("fake_fn",)),
                                               "H3": ("missing", ("fake_missing",))})
    monkeypatch.setattr(studies_pkg, "list_studies", lambda: {"fake_sweep": "sweep", "fake_fn": "function",
                                                              "fake_beyond": "function"})
    monkeypatch.setattr(studies_pkg, "get_study", lambda name: registry[name])
    claims = {
        "H1": Claim("H1", "The sum of squares is 14.", ("fake_sweep",), "reproduced: sum_y = 14", _judge_h1),
        "H2": Claim("H2", "The value is two.", ("fake_fn",), "partly: always", _judge_h2),
        "H3": Claim("H3", "A study we do not have.", ("fake_missing",), "reproduced: never", _judge_h2),
    }
    monkeypatch.setattr(rep, "_claims", lambda: (claims, {}))
    monkeypatch.setattr(claims_mod, "CLAIMS", claims)
    fake_tasks.CALLS.clear()
    return fn


def test_runs_judges_and_resumes_without_rerunning(tmp_path, fake, client):
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert sorted(fake_tasks.CALLS) == [1, 2, 3] and fake.calls == 1
    assert doc["studies"]["fake_sweep"]["state"] == "done" and doc["studies"]["fake_fn"]["state"] == "done"
    assert doc["studies"]["fake_missing"]["state"] == "not run"
    assert {k: v["status"] for k, v in doc["claims"].items()} == {"H1": "reproduced", "H2": "partly", "H3": "not run"}
    assert doc["claims"]["H1"]["numbers"] == {"sum_y": 14.0}
    assert doc["failed"] == []
    assert json.loads((tmp_path / "verdicts.json").read_text()) == doc
    assert json.loads((tmp_path / "fake_fn" / "headline.json").read_text()) == {"value": 2.0, "size": "ci"}

    again = rep.reproduce(tmp_path, size="ci", client=client)  # finished: nothing runs again
    assert sorted(fake_tasks.CALLS) == [1, 2, 3] and fake.calls == 1
    assert again["studies"]["fake_sweep"]["state"] == "resumed" and again["studies"]["fake_fn"]["state"] == "resumed"
    assert again["claims"]["H1"]["status"] == "reproduced"


def test_interrupted_sweep_resumes_only_its_missing_cases(tmp_path, fake, client):
    rep.reproduce(tmp_path, size="ci", client=client)
    cases = sorted((tmp_path / "fake_sweep" / "cases").glob("*.nc"))
    cases[0].unlink()  # as if killed before this case was written
    fake_tasks.CALLS.clear()
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert len(fake_tasks.CALLS) == 1 and fake.calls == 1
    assert doc["studies"]["fake_sweep"]["state"] == "done" and doc["claims"]["H1"]["status"] == "reproduced"


def test_a_sweep_changed_after_its_analysis_is_analysed_again_not_recomputed(tmp_path, fake, client):
    import os

    rep.reproduce(tmp_path, size="ci", client=client)
    results = tmp_path / "fake_sweep" / "results.nc"
    t = (tmp_path / "fake_sweep" / "headline.json").stat().st_mtime
    os.utime(results, (t + 1, t + 1))  # within the slack of a fresh clone's checkout: finished
    ANALYSED.clear()
    rep.reproduce(tmp_path, size="ci", client=client)
    assert ANALYSED == []
    os.utime(results, (t + 10, t + 10))  # e.g. the source of a SOURCE study was extended
    fake_tasks.CALLS.clear()
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert ANALYSED == [1] and fake_tasks.CALLS == [] and doc["studies"]["fake_sweep"]["state"] == "done"


def test_a_failing_study_is_recorded_the_others_go_on(tmp_path, fake, client):
    fake.fail = True
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    rec = doc["studies"]["fake_fn"]
    assert rec["state"] == "failed" and rec["error"] == "RuntimeError: fake_fn fails on purpose"
    assert "Traceback" in (tmp_path / "fake_fn" / "error.txt").read_text()
    assert doc["studies"]["fake_sweep"]["state"] == "done"  # ran after the failure
    assert doc["failed"] == ["fake_fn"]
    assert doc["claims"]["H2"]["status"] == "error" and "fake_fn failed" in doc["claims"]["H2"]["notes"][0]
    assert doc["claims"]["H1"]["status"] == "reproduced"
    fake.fail = False  # fixed: the next call runs it, and only it
    fake_tasks.CALLS.clear()
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert doc["failed"] == [] and fake.calls == 2 and fake_tasks.CALLS == []
    assert not (tmp_path / "fake_fn" / "error.txt").exists()


def test_only_runs_the_named_study_and_still_judges_the_others(tmp_path, fake, client):
    doc = rep.reproduce(tmp_path, size="ci", client=client, only="fake_sweep")
    assert fake.calls == 0 and doc["studies"]["fake_fn"]["state"] == "skipped"
    assert doc["claims"]["H1"]["status"] == "reproduced" and doc["claims"]["H2"]["status"] == "not run"


def test_a_partly_computed_sweep_not_run_this_time_is_reported_incomplete(tmp_path, fake, client):
    """Cases committed part by part (a long study resumed over sessions): the report counts
    them, judges the claim provisionally on the cases there, and says how to resume, instead of
    a bare "skipped"/"not run"."""
    rep.reproduce(tmp_path, size="ci", client=client, only="fake_sweep")
    (tmp_path / "fake_sweep" / "headline.json").unlink()
    sorted((tmp_path / "fake_sweep" / "cases").glob("*.nc"))[0].unlink()  # 2 of 3 cases left
    doc = rep.reproduce(tmp_path, size="ci", client=client, only="fake_fn")
    rec = doc["studies"]["fake_sweep"]
    assert rec["state"] == "incomplete" and rec["cases"] == 3 and rec["cases_committed"] == 2
    # judged, provisionally, on the analysis of the 2 cases there (1 + 4 = 5: not the 14 of the claim)
    h1 = doc["claims"]["H1"]
    assert h1["status"] == "not reproduced" and h1["numbers"] == {"sum_y": 5.0} and h1["provisional"] is True
    assert any("provisional: judged on the 2 finished of 3 cases of fake_sweep" in n
               and "--size ci --only fake_sweep" in n for n in h1["notes"])
    assert json.loads((tmp_path / "fake_sweep" / "fake_sweep.partial.json").read_text())["partial"] == {"cases": 3, "done": 2}
    assert not (tmp_path / "fake_sweep" / "headline.json").exists()  # still unfinished: the next call resumes it
    assert doc["claims"]["H2"]["provisional"] is False
    page = (tmp_path / "index.html").read_text()
    assert "state-incomplete" in page and "2 of 3 cases on disk" in page
    assert "class='provisional'" in _section(page, "H1") and "fake_sweep.partial.json" in page
    assert doc["studies"]["fake_fn"]["state"] == "done"  # a study without cases is never "incomplete"


def test_partial_analyses_the_cases_on_disk_and_runs_none(tmp_path, fake, client):
    """``Study.partial`` (``polypwfs study NAME --partial``): the cases there, the missing ones
    NaN; its own files, never ``headline.json``; one line when there is nothing to analyse."""
    study = FakeSweep("fake_sweep", _analyse, _plot)
    with pytest.raises(ValueError, match=r"--partial: no finished case of fake_sweep \(ci size\)"):
        study.partial(tmp_path, size="ci")
    study.run(tmp_path, size="ci", client=client)
    (tmp_path / "headline.json").unlink()
    by_x = {int(json.loads(xr.open_dataset(f).attrs["coords"])["task.x"]): f for f in (tmp_path / "cases").glob("*.nc")}
    by_x[3].unlink()  # 1 + 4 left
    fake_tasks.CALLS.clear()
    table, results = study.partial(tmp_path, size="ci")
    assert fake_tasks.CALLS == []
    assert table == {"partial": {"cases": 3, "done": 2}, "sum_y": 5.0}
    assert int(results["status"].sum()) == 1
    assert json.loads((tmp_path / "fake_sweep.partial.json").read_text()) == table
    assert (tmp_path / "fake_sweep.partial.png").stat().st_size > 0 and not (tmp_path / "headline.json").exists()


def _section(page: str, cid: str) -> str:
    m = re.search(rf'<section class="claim" id="{cid}">(.*?)</section>', page, re.S)
    assert m, f"no section for {cid}"
    return m.group(1)


def test_report_shows_each_claim_with_its_computed_status(tmp_path, fake, client):
    rep.reproduce(tmp_path, size="ci", client=client)
    page = (tmp_path / "index.html").read_text()
    for cid, status in (("H1", "reproduced"), ("H2", "partly"), ("H3", "not run")):
        section = _section(page, cid)
        assert re.search(rf'<span class="badge"[^>]*>{status}</span>', section), (cid, status)
    h1 = _section(page, "H1")
    assert "The sum of squares is 14." in h1 and "reproduced: sum_y = 14" in h1
    assert re.search(r"<td>sum_y</td><td class=\"num\">14</td>", h1)
    assert 'href="fake_sweep/results.nc"' in h1 and 'href="fake_sweep/headline.json"' in h1
    assert 'href="fake_sweep/cases/"' in h1
    assert '<img src="fake_sweep/figure.png"' in h1 and (tmp_path / "fake_sweep" / "figure.png").exists()
    assert "<img" not in _section(page, "H2")  # the function study drew no figure
    assert "half of it" in _section(page, "H2")
    assert "<script" not in page and not re.search(r'(src|href)="https?://', page)  # self-contained


def test_report_flips_with_the_numbers(tmp_path, fake, client, monkeypatch):
    """The badge follows the judge: a headline that breaks the claim reads 'not reproduced'."""
    SPEC_BAD = dict(SPEC, grid={"task.x": [1, 2, 4]})  # 1 + 4 + 16 = 21
    fake_study = FakeSweep("fake_sweep", _analyse)
    object.__setattr__(fake_study, "spec", lambda size="full": json.loads(json.dumps(SPEC_BAD)))
    registry = {"fake_sweep": fake_study, "fake_fn": fake}
    monkeypatch.setattr(studies_pkg, "get_study", lambda name: {**registry, "fake_beyond": BEYOND_FN}[name])
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert doc["claims"]["H1"]["status"] == "not reproduced" and doc["claims"]["H1"]["numbers"] == {"sum_y": 21.0}
    assert re.search(r'<span class="badge"[^>]*>not reproduced</span>', _section((tmp_path / "index.html").read_text(), "H1"))


def test_failed_write_keeps_the_previous_report(tmp_path, fake, client, monkeypatch):
    rep.reproduce(tmp_path, size="ci", client=client)
    before = {p: (tmp_path / p).read_text() for p in ("index.html", "verdicts.json")}

    def boom(*args, **kwargs):
        raise RuntimeError("the report fails half-way")

    monkeypatch.setattr(rep, "render_html", boom)
    with pytest.raises(RuntimeError):
        rep.reproduce(tmp_path, size="ci", client=client)
    assert (tmp_path / "index.html").read_text() == before["index.html"]  # untouched, not truncated
    assert not list(tmp_path.glob(".index.html.*")) and not list(tmp_path.glob(".verdicts.json.*"))


def test_a_folder_keeps_one_size(tmp_path, fake, client):
    rep.reproduce(tmp_path, size="ci", client=client, only="fake_sweep")
    with pytest.raises(ValueError, match=r"^size: .* holds a --size ci reproduction"):
        rep.reproduce(tmp_path, size="full", client=client)


@pytest.mark.parametrize("kwargs, message", [
    ({"size": "huge"}, "size: must be 'ci' or 'full'"),
    ({"workers": 2, "scheduler": "tcp://localhost:8786"}, "workers: not with scheduler"),
    ({"only": "fake_sweep,nope"}, "only: unknown study 'nope'"),
])
def test_bad_arguments_are_refused_before_any_work(tmp_path, fake, kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        rep.reproduce(tmp_path / "out", **kwargs)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


# ---------------------------------------------------------------- command line
@pytest.fixture(scope="module")
def cli():
    _register_all()
    return CliRunner()


@pytest.mark.parametrize("args, message", [
    (["--workers", "2", "--scheduler", "tcp://h:8786"], "error: --workers: not with --scheduler"),
    (["--size", "huge"], "error: --size: must be 'full' or 'ci' (got 'huge')"),
    (["--only", "og_tracking,nonsense"], "error: --only: unknown study 'nonsense' (allowed: dispersion, case1_bands"),
    (["--workers", "0"], "error: --workers: must be between 1 and 4096 (got 0)"),
])
def test_cli_one_line_errors(tmp_path, cli, args, message):
    r = cli.invoke(app, ["reproduce", "--out", str(tmp_path / "o"), *args])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(message), lines
    assert not (tmp_path / "o").exists()


def test_cli_missing_out_and_file_as_out(tmp_path, cli):
    r = cli.invoke(app, ["reproduce", "--size", "ci"])
    assert r.exit_code == 2 and r.stderr.strip() == "error: --out: required (the folder of the reproduction)"
    f = tmp_path / "file"
    f.write_text("")
    r = cli.invoke(app, ["reproduce", "--out", str(f)])
    assert r.exit_code == 2 and r.stderr.strip().startswith("error: --out:") and len(r.stderr.strip().splitlines()) == 1


def test_cli_exit_code_follows_failures(tmp_path, cli, fake, client, monkeypatch):
    real = rep.reproduce
    monkeypatch.setattr(rep, "reproduce", lambda out, **kw: real(out, **{**kw, "client": client, "workers": None}))
    fake.fail = True
    r = cli.invoke(app, ["reproduce", "--out", str(tmp_path), "--size", "ci"])
    assert r.exit_code == 1, r.output
    assert json.loads(r.stdout) == {"H1": "reproduced", "H2": "error", "H3": "not run", "fake_beyond/small": "met"}
    assert "failed studies: fake_fn" in r.stderr
    fake.fail = False
    r = cli.invoke(app, ["reproduce", "--out", str(tmp_path), "--size", "ci"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["H2"] == "partly"
    r = cli.invoke(app, ["reproduce", "--out", str(tmp_path), "--size", "full"])
    assert r.exit_code == 2 and r.stderr.strip().startswith("error: --size:")


def test_order_runs_every_claimed_study_and_sources_first():
    """The real ORDER: every study a claim names runs, and a SOURCE study after its source."""
    from polypwfs.studies import get_study, list_studies

    for cid, (_, names) in rep.CLAIM_TITLES.items():
        assert set(names) <= set(rep.ORDER), cid
    assert sorted(rep.CLAIM_TITLES, key=lambda c: int(c[1:])) == [f"H{i}" for i in range(1, 15)]
    assert rep.ORDER.index("limiting_magnitude") < rep.ORDER.index("residual_psd")
    for name in set(rep.ORDER) & set(list_studies()):
        source = getattr(get_study(name), "source", None)
        if source:
            assert rep.ORDER.index(source) < rep.ORDER.index(name), name


# ---------------------------------------------------------------- beyond the paper
def _card(page: str, name: str) -> str:
    m = re.search(rf'<section class="claim beyond" id="{name}">(.*?)</section>', page, re.S)
    assert m, f"no card for {name}"
    return m.group(1)


def test_beyond_studies_run_after_the_paper_and_their_goals_are_judged(tmp_path, fake, client):
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert list(doc["studies"]) == ["fake_fn", "fake_sweep", "fake_missing", "fake_beyond"]
    assert BEYOND_FN.calls == 1 and doc["studies"]["fake_beyond"]["state"] == "done"
    assert json.loads((tmp_path / "fake_beyond" / "headline.json").read_text()) == {"error_nm": 4.0, "size": "ci"}
    b = doc["beyond"]["fake_beyond"]
    assert b["status"] == "met" and b["goals"]["fake_beyond/small"]["status"] == "met"
    assert b["goals"]["fake_beyond/small"]["numbers"] == {"error_nm": 4.0}
    assert b["rows"] == [["error of the fake", 4.0, "nm"]]
    page = (tmp_path / "index.html").read_text()
    card = _card(page, "fake_beyond")
    assert "Item 0: measure the error." in card and "met: error_nm &lt; 10" in card
    assert re.search(r'<span class="badge"[^>]*>met</span>', card)
    assert re.search(r'<td>error of the fake</td><td class="num">4</td><td class="unit">nm</td>', card)
    assert page.index("<h2 id='beyond'>Beyond the paper</h2>") > page.index("<h2>Claims</h2>")

    again = rep.reproduce(tmp_path, size="ci", client=client)  # finished: not run again
    assert BEYOND_FN.calls == 1 and again["studies"]["fake_beyond"]["state"] == "resumed"
    assert again["beyond"]["fake_beyond"]["status"] == "met"


def test_a_goal_missed_by_the_headline_reads_not_met(tmp_path, fake, client):
    BEYOND_FN.headline = {"error_nm": 12.0}
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert doc["beyond"]["fake_beyond"]["goals"]["fake_beyond/small"]["status"] == "not met"
    assert doc["beyond"]["fake_beyond"]["status"] == "not met"
    card = _card((tmp_path / "index.html").read_text(), "fake_beyond")
    assert re.search(r'<span class="badge"[^>]*>not met</span>', card) and ">met</span>" not in card


def test_paper_only_skips_the_studies_beyond_but_still_shows_their_results(tmp_path, fake, client):
    doc = rep.reproduce(tmp_path, size="ci", client=client, paper_only=True)
    assert BEYOND_FN.calls == 0 and doc["studies"]["fake_beyond"]["state"] == "skipped"
    assert doc["beyond"]["fake_beyond"]["status"] == "not run"
    assert doc["beyond"]["fake_beyond"]["goals"]["fake_beyond/small"]["status"] == "not run"
    rep.reproduce(tmp_path, size="ci", client=client, only="fake_beyond")  # runs it, and only it
    assert BEYOND_FN.calls == 1
    doc = rep.reproduce(tmp_path, size="ci", client=client, paper_only=True)
    assert BEYOND_FN.calls == 1 and doc["beyond"]["fake_beyond"]["status"] == "met"


def test_a_failing_study_beyond_is_recorded_and_its_goals_read_error(tmp_path, fake, client):
    BEYOND_FN.fail = True
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    assert doc["failed"] == ["fake_beyond"] and doc["studies"]["fake_sweep"]["state"] == "done"
    assert doc["beyond"]["fake_beyond"]["goals"]["fake_beyond/small"]["status"] == "error"
    assert doc["beyond"]["fake_beyond"]["status"] == "error"


def test_a_judge_returning_a_claim_status_is_an_error(tmp_path, fake, client, monkeypatch):
    described, goals = rep._goals()
    bad = {"fake_beyond/small": Goal("fake_beyond/small", "fake_beyond", "t", "s", "r", lambda h: Verdict("reproduced"))}
    monkeypatch.setattr(rep, "_goals", lambda: (described, bad))
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    g = doc["beyond"]["fake_beyond"]["goals"]["fake_beyond/small"]
    assert g["status"] == "error" and "'reproduced'" in g["notes"][0]


def test_a_headline_table_that_raises_is_a_note_not_a_crash(tmp_path, fake, client, monkeypatch):
    described, goals = rep._goals()
    broken = {"fake_beyond": BeyondStudy("fake_beyond", "t", "i", lambda h: [("x", h["no such key"], "")])}
    monkeypatch.setattr(rep, "_goals", lambda: (broken, goals))
    doc = rep.reproduce(tmp_path, size="ci", client=client)
    b = doc["beyond"]["fake_beyond"]
    assert b["rows"] == [] and b["notes"][0].startswith("headline table: KeyError") and b["status"] == "met"


def test_only_and_paper_only_refuse_a_study_beyond(tmp_path):
    assert rep.check_only("adc_feedback,dispersion") == ("adc_feedback", "dispersion")
    with pytest.raises(ValueError, match=r"^only: 'adc_feedback' is beyond the paper, not with paper_only"):
        rep.check_only("adc_feedback,dispersion", paper_only=True)


def test_cli_paper_only_with_a_study_beyond_is_one_line(tmp_path, cli):
    r = cli.invoke(app, ["reproduce", "--out", str(tmp_path / "o"), "--paper-only", "--only", "ncpa"])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: --only: 'ncpa' is beyond the paper, not with --paper-only"), lines
    assert not (tmp_path / "o").exists()


def test_beyond_lists_every_registered_study_beyond_the_paper():
    """The real BEYOND: each study of issue #10 is a registered study, described for the report,
    not a paper study, and every goal belongs to one of them."""
    from polypwfs.studies import list_studies
    from polypwfs.studies.goals import load_goals

    described, goals = load_goals()
    assert set(rep.BEYOND) == set(described) and len(rep.BEYOND) == 7
    assert set(rep.BEYOND) <= set(list_studies()) and not set(rep.BEYOND) & set(rep.ORDER)
    assert {g.study for g in goals.values()} <= set(rep.BEYOND)


def test_commit_is_dirty_only_when_the_package_source_changed(tmp_path):
    """The report's ``commit`` marks ``+dirty`` for a changed package file, not for results."""
    import shutil
    import subprocess

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    repo = tmp_path / "clone"
    (repo / "src" / "pkg").mkdir(parents=True)
    (repo / "docs" / "results").mkdir(parents=True)
    (repo / "src" / "pkg" / "mod.py").write_text("x = 1\n")
    (repo / "docs" / "results" / "verdicts.json").write_text("{}\n")

    def git(*args) -> str:
        return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout.strip()

    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "first")
    sha = git("rev-parse", "--short=12", "HEAD")
    package = repo / "src" / "pkg"
    assert rep._git_commit(package) == sha
    (repo / "docs" / "results" / "verdicts.json").write_text('{"new": 1}\n')  # an output changed
    assert rep._git_commit(package) == sha
    (package / "mod.py").write_text("x = 2\n")  # the code changed
    assert rep._git_commit(package) == sha + "+dirty"
