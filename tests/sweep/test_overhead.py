"""The sweep's per-case overhead accounting and the worker's cache of built systems (no cluster)."""

import pickle

import pytest

from polypwfs.sweep import engine
from polypwfs.sweep.engine import case_overhead


def _case(worker, start, end, frames, wall, received, written, group="g"):
    return {"worker": worker, "start": start, "end": end, "frames_s": frames, "run_s": frames + 0.1,
            "case_wall_s": wall, "received": received, "written": written, "group": group,
            "cpu_s": 3.0, "frames_cpu_s": 2.7}


def test_overhead_adds_worker_time_outside_frames_idle_time_and_delivery():
    # worker A: prepare [0, 10], case 1 [10.5, 14.5], case 2 [15, 19]; worker B waits for the
    # prepare (its gap before 10 is a calibration wait, not a per-case cost): case 3 [10.2, 14.2]
    prepared = {"g": {"start": 0.0, "end": 10.0, "worker": "A"}}
    timeline = [
        _case("A", 10.5, 14.5, 3.6, 4.0, 14.6, 14.7),
        _case("A", 15.0, 19.0, 3.6, 4.0, 19.1, 19.2),
        _case("B", 10.2, 14.2, 3.6, 4.0, 14.3, 14.4),
    ]
    out = case_overhead(timeline, prepared)
    # outside frames 0.4 s each; idle: 0.5 (after the prepare), 0.5 (after case 1), 0.2 (B after
    # the prepare's end, its first task); delivery 0.2 s each: (0.4 * 3 + 1.2 + 0.6) / 3 = 1.0 s
    assert out["cases"] == 3
    assert out["idle_s"] == pytest.approx(0.4)
    assert out["transfer_s"] + out["write_s"] == pytest.approx(0.2)
    assert out["per_case_s"] == pytest.approx(1.0)
    assert out["fraction"] == pytest.approx(1.0 / 4.0)
    assert out["run_outside_frames_s"] == pytest.approx(0.1)
    assert out["cpu_fraction"] == pytest.approx(0.1)  # 1 - 2.7 / 3.0
    # each worker's first case left out: case 2 only, (0.4 + 0.5 + 0.2) / 4
    assert out["fraction_after_first"] == pytest.approx(0.275)
    # a first case counts its wait after the prepare's end; with no prepare (a resumed group
    # loaded from the cache), the worker's start is not a per-case cost
    assert case_overhead([_case("B", 12.0, 16.0, 3.6, 4.0, 16.1, 16.2)], prepared)["idle_s"] == pytest.approx(2.0)
    assert case_overhead([_case("B", 12.0, 16.0, 3.6, 4.0, 16.1, 16.2)], {})["idle_s"] == 0.0


def test_worker_keeps_the_systems_that_fit_and_loads_each_once(tmp_path, monkeypatch):
    loads = []
    real = engine._load_system
    monkeypatch.setattr(engine, "_load_system", lambda path: loads.append(path.name) or real(path))
    monkeypatch.setattr(engine, "_SYSTEMS", engine.OrderedDict())
    infos = {}
    for key in "ab":
        path = tmp_path / f"{key}.pkl"
        path.write_bytes(pickle.dumps({"system": key, "payload": bytes(1000)}))
        infos[key] = {"key": key, "path": str(path)}
    size = (tmp_path / "a.pkl").stat().st_size
    monkeypatch.setattr(engine, "_systems_budget", lambda: 2.5 * size)  # room for both
    for key in "abab":
        system, built, _ = engine._system_for(infos[key])
        assert system["system"] == key and not built
    assert loads == ["a.pkl", "b.pkl"]  # alternating groups: each system read once
    monkeypatch.setattr(engine, "_systems_budget", lambda: 1.5 * size)  # room for one
    engine._SYSTEMS.clear()
    loads.clear()
    for key in "abab":
        assert engine._system_for(infos[key])[0]["system"] == key
    assert loads == ["a.pkl", "b.pkl", "a.pkl", "b.pkl"]  # the current one only
