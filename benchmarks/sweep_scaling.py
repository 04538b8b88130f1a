"""Sweep engine scaling: 8 demo cases in 2 sensor groups on 1 and on 2 dask workers.

The ``demo`` system (4 m, 80 px pupil, 100 KL modes, 500 Hz, made noise-free with the ideal detector, no OG tracking) with two
sensors of equal cost, Z+Y and J+H (two calibrations), times r0 = 8, 10, 12, 16 cm (reset, no
rebuild), 0.5 s (250 frames) per case. Each run starts from an empty output folder and an empty
cache, on a LocalCluster started beforehand (1 thread per worker), so the wall times hold the
two calibrations, the cases, the scheduling and the I/O, and not the cluster's start.

Prints one JSON line: cases, wall_1_s, wall_2_s, speedup_2_workers, calibrations (per run), and
the per-case overhead of the 1-worker run from the engine's timeline (``summary["overhead"]``,
:func:`polypwfs.sweep.engine.case_overhead`): per case, the case's wall time on the worker minus
its loop frames (validation, system, reset, run() outside the frames, outputs, Dataset), plus the
worker's idle time before it (scheduling), plus the time from its end on the worker to its file
written by the driver (transfer, notification, atomic write). ``overhead_fraction`` = that mean /
the mean in-worker case wall time (``case_s``); ``overhead_fraction_after_first`` the same
without each worker's first case (it also pays the process's one-off imports);
``scheduling_io_fraction`` the part of it that is scheduling and I/O only (the issue's
measure: worker idle, transfer, the driver's atomic write, Dataset assembly, configuration
validation, loading the built system), leaving out the case's own set-up work that any
``polypwfs run`` also does (``reset``: drawing the case's turbulence for its seed; ``run()``
outside the frames; outputs);
``cpu_overhead_fraction`` the in-worker part in CPU time (1 - frames' CPU / case CPU, robust to
a loaded machine); ``overhead`` holds the phases. Also
``throughput_overhead_fraction`` = (wall_1_s - calibration time - fixed_s) / (cases x mean
loop frames) - 1, the same seen end to end, and ``fixed_s`` (the per-sweep driver costs, paid
once whatever the number of cases: spec expansion and resume check, grouping and submission,
the final assembly of results.nc), ``total_overhead_fraction`` (everything but calibrations and
loop frames, per loop frame time), CPU seconds (``cpu_1_s``/``cpu_2_s``: driver + workers) and
the load average before and after.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

SPEC = {
    "name": "sweep_scaling",
    "base": "demo",
    "set": {"source.magnitude": None, "detector.kind": "ideal", "pyramid.wavelengths_per_band": 1, "run.duration": "0.5 s", "run.settle_time": "0.1 s", "optical_gain.tracking": False, "optical_gain.compensation": False},
    "grid": {"pyramid.bands": [["Z", "Y"], ["J", "H"]], "atmosphere.r0": ["8 cm", "10 cm", "12 cm", "16 cm"]},
}


def _cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def timed_sweep(n_workers: int, folder: Path) -> tuple[float, dict, object, float]:
    """Wall time, summary, results and CPU seconds (driver + workers) of one sweep."""
    from dask.distributed import Client, LocalCluster

    from polypwfs.sweep import run_sweep

    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.wait_for_workers(n_workers)
        cpu0 = sum(client.run(_cpu_s).values()) + _cpu_s()
        t0 = time.perf_counter()
        ds = run_sweep(SPEC, folder / f"out{n_workers}", client, cache=folder / f"cache{n_workers}")
        wall = time.perf_counter() - t0
        cpu = sum(client.run(_cpu_s).values()) + _cpu_s() - cpu0
    return wall, json.loads(ds.attrs["summary"]), ds, cpu


def main() -> dict:
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    with tempfile.TemporaryDirectory() as tmp:
        wall_1, summary_1, ds_1, cpu_1 = timed_sweep(1, Path(tmp))
        wall_2, summary_2, ds_2, cpu_2 = timed_sweep(2, Path(tmp))
    n = int(ds_1.attrs["n_cases"])
    frames_total = float(ds_1["wall_s"].sum())
    fixed = summary_1["driver_setup_s"] + summary_1["assemble_s"]
    over = summary_1["overhead"]
    return {
        "benchmark": "sweep_scaling",
        "cases": n,
        "wall_1_s": round(wall_1, 2),
        "wall_2_s": round(wall_2, 2),
        "speedup_2_workers": round(wall_1 / wall_2, 3),
        "calibrations": summary_2["calibrations"],
        "calibrations_1_worker": summary_1["calibrations"],
        "overhead_fraction": over["fraction"],
        "overhead_fraction_after_first": over["fraction_after_first"],
        "scheduling_io_fraction": round(sum(over[k] for k in ("idle_s", "transfer_s", "write_s", "dataset_s", "config_s",
                                                             "system_s")) / over["case_wall_s"], 4),
        "cpu_overhead_fraction": over["cpu_fraction"],
        "overhead_fraction_2_workers": summary_2["overhead"]["fraction"],
        "throughput_overhead_fraction": round((wall_1 - summary_1["prepare_s"] - fixed) / frames_total - 1, 4),
        "fixed_s": round(fixed, 3),
        "total_overhead_fraction": round((wall_1 - summary_1["prepare_s"]) / frames_total - 1, 4),
        "case_s": over["case_wall_s"],
        "frames_s": over["frames_s"],
        "overhead": over,
        "calibration_s": round(summary_1["prepare_s"], 2),
        "failed": summary_1["failed"] + summary_2["failed"],
        "cpu_1_s": round(cpu_1, 1),
        "cpu_2_s": round(cpu_2, 1),
        "cpus": len(os.sched_getaffinity(0)),
        "loadavg_before": load_before,
        "loadavg": Path("/proc/loadavg").read_text().split()[:3],
    }


if __name__ == "__main__":
    print(json.dumps(main()))
    sys.stdout.flush()
