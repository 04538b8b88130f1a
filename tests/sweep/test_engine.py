"""The sweep engine on a LocalCluster: 1 vs 2 workers, cache reuse, a driver SIGKILLed and
resumed, a worker that dies mid-case, a case that raises."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from polypwfs.sweep import TIMING_VARIABLES, run_sweep

HERE = Path(__file__).parent


def physics(ds):
    """Every variable that must not depend on the machine (timings aside)."""
    return ds.drop_vars([v for v in TIMING_VARIABLES if v in ds])


def assert_identical(a, b):
    a, b = physics(a), physics(b)
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)  # bit for bit
    for name in a.coords:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)


@pytest.fixture(scope="module")
def clean(tiny_spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    ds = run_sweep(tiny_spec, out, workers=1)
    return out, ds


def test_one_run_results(clean):
    out, ds = clean
    summary = json.loads(ds.attrs["summary"])
    assert summary["computed"] == 4 and summary["failed"] == 0
    assert summary["calibrations"] == 2  # one per sensor, not one per case
    assert ds["strehl_k"].dims == ("pyramid_bands", "atmosphere_r0", "repeat")
    assert list(ds["pyramid_bands"].values) == ["H", "J,H"]
    np.testing.assert_array_equal(ds["atmosphere_r0"].values, [0.08, 0.16])  # SI
    assert ds["psd"].dims[-1] == "psd_frequency" and (ds["status"] == 0).all()
    # better seeing, better Strehl, on both sensors (a physical trend the engine must not scramble)
    assert (ds["strehl_k"].sel(atmosphere_r0=0.16) > ds["strehl_k"].sel(atmosphere_r0=0.08)).all()
    assert yaml.safe_load(ds.attrs["spec"])["grid"]["atmosphere.r0"] == ["8 cm", "16 cm"]
    assert len(list((out / "cases").glob("*.nc"))) == 4


def test_two_workers_identical_and_cache_reused(clean, tiny_spec, tmp_path):
    out, ds1 = clean
    ds2 = run_sweep(tiny_spec, tmp_path, workers=2, cache=out / "cache")
    assert json.loads(ds2.attrs["summary"])["calibrations"] == 0  # the cached systems
    assert_identical(ds1, ds2)


def test_rerun_computes_nothing(clean, tiny_spec):
    out, ds1 = clean
    again = run_sweep(tiny_spec, out, workers=1)
    summary = json.loads(again.attrs["summary"])
    assert summary["computed"] == 0 and summary["resumed"] == 4 and summary["calibrations"] == 0
    assert_identical(ds1, again)


def test_cases_run_in_the_specs_order_across_groups(clean, tiny_spec, tmp_path):
    """The first grid axis is outermost: r0 = 8 cm on both sensors before 16 cm, not sensor by
    sensor (a study puts its claim's cases first, docs/sweeps.md)."""
    out, _ = clean
    spec = dict(tiny_spec, grid={"atmosphere.r0": ["8 cm", "16 cm"], "pyramid.bands": [["H"], ["J", "H"]]})
    events = []
    run_sweep(spec, tmp_path, workers=1, cache=out / "cache", progress=events.append)
    labels = [e["label"] for e in events if e["event"] == "case"]
    assert [lab.split("atmosphere.r0=")[1].split(",")[0] for lab in labels] == ["8 cm", "8 cm", "16 cm", "16 cm"], labels


def test_corrupt_cache_entry_is_rebuilt(clean, tiny_spec, tmp_path):
    out, ds1 = clean
    cache = tmp_path / "cache"
    (cache / "systems").mkdir(parents=True)
    for pkl in (out / "cache" / "systems").glob("*.pkl"):
        (cache / "systems" / pkl.name).write_bytes(pkl.read_bytes()[:1000])  # truncated
    events = []
    spec = dict(tiny_spec, grid={"pyramid.bands": [["H"]], "atmosphere.r0": ["8 cm"]})
    ds = run_sweep(spec, tmp_path / "out", workers=1, cache=cache, progress=events.append)
    assert json.loads(ds.attrs["summary"])["calibrations"] == 1
    assert any(e["event"] == "warning" and "unreadable" in e["message"] for e in events)
    np.testing.assert_array_equal(ds["strehl_k"].values[0, 0], ds1["strehl_k"].sel(pyramid_bands="H", atmosphere_r0=0.08).values)


def test_driver_sigkilled_then_resumed(clean, tiny_spec, tmp_path):
    out = tmp_path / "killed"
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(yaml.safe_dump(tiny_spec))
    cmd = [sys.executable, "-c", "from polypwfs.cli import main; main()", "sweep", str(spec_path), "--out", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not list((out / "cases").glob("*.nc")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the orphaned dask worker processes of that driver
        except ProcessLookupError:
            pass
    done = len(list((out / "cases").glob("*.nc")))
    assert 1 <= done < 4, done
    ds = run_sweep(tiny_spec, out, workers=1)
    summary = json.loads(ds.attrs["summary"])
    assert summary["resumed"] == done and summary["computed"] == 4 - done
    assert_identical(clean[1], ds)


def test_killed_worker_retried_and_failing_case_recorded(tiny_spec, tmp_path, monkeypatch):
    from polypwfs.cli import _register_all, app

    marker = tmp_path / "killed-once"
    monkeypatch.setenv("POLYPWFS_TEST_MARKER", str(marker))
    monkeypatch.syspath_prepend(str(HERE))  # dask's spawned workers start from the driver's sys.path
    spec = {
        "base": "demo", "set": dict(tiny_spec["set"], **{"pyramid.bands": ["H"]}),
        "grid": {"control.gain": [0.3, 0.4, 0.5]}, "hooks": {"step": "sweep_test_hooks:faulty"},
    }
    path = tmp_path / "faulty.yaml"
    path.write_text(yaml.safe_dump(spec))
    _register_all()
    res = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1"])
    assert marker.exists(), res.output  # the worker did die in case control.gain = 0.4
    assert res.exit_code == 1  # one case failed: non-zero at the end, after every case ran
    doc = json.loads(res.stdout[res.stdout.index("{"):])
    assert doc["summary"]["failed"] == 1 and doc["summary"]["computed"] == 3
    import xarray as xr

    ds = xr.load_dataset(tmp_path / "out" / "results.nc")
    np.testing.assert_array_equal(ds["status"].values[:, 0], [0, 0, 1])
    assert np.isfinite(ds["strehl_k"].values[1, 0])  # the retried case completed
    assert ds["error"].values[2, 0] == "ValueError: this case fails on purpose"
