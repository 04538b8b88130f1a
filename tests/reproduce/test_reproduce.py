"""``polypwfs reproduce`` on two fake studies: resume, failure isolation, verdicts, the report.

The fake sweep study ``fake_sweep`` squares ``task.x`` on an in-process dask worker
(``reproduce_fake_tasks.square`` counts its calls); the fake function study ``fake_fn`` counts its calls
and can be made to raise. Claims ``H1`` (on ``fake_sweep``) and ``H2`` (on ``fake_fn``) are
registered with judges whose verdict follows from the headline numbers; the real paper studies
are not run here (tests/studies run each at ci size).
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
    def __init__(self):
        self.calls = 0
        self.fail = False

    def __call__(self, out, *, size="full", progress=None):
        self.calls += 1
        if self.fail:
            raise RuntimeError("fake_fn fails on purpose\nsecond line")
        Path(out).mkdir(parents=True, exist_ok=True)
        if progress:
            progress("only step", 1, 1)
        return {"value": 2.0, "size": size}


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


@pytest.fixture
def fake(monkeypatch):
    fn = FakeFunction()
    registry = {"fake_sweep": FakeSweep("fake_sweep", _analyse, _plot), "fake_fn": fn}
    monkeypatch.setattr(rep, "ORDER", ("fake_fn", "fake_sweep", "fake_missing"))
    monkeypatch.setattr(rep, "CLAIM_TITLES", {"H1": ("sum of squares", ("fake_sweep",)), "H2": ("two", ("fake_fn",)),
                                               "H3": ("missing", ("fake_missing",))})
    monkeypatch.setattr(studies_pkg, "list_studies", lambda: {"fake_sweep": "sweep", "fake_fn": "function"})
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
    monkeypatch.setattr(studies_pkg, "get_study", lambda name: registry[name])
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
    assert json.loads(r.stdout) == {"H1": "reproduced", "H2": "error", "H3": "not run"}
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
