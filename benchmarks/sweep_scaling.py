"""Sweep engine scaling: 8 demo cases in 2 sensor groups on 1 and on 2 dask workers.

The ``demo`` system (4 m, 80 px pupil, 100 KL modes, 500 Hz, made noise-free with the ideal detector, no OG tracking) with two
sensors of equal cost, Z+Y and J+H (two calibrations), times r0 = 8, 10, 12, 16 cm (reset, no
rebuild), 0.5 s (250 frames) per case. Each run starts from an empty output folder and an empty
cache, on a LocalCluster started beforehand (1 thread per worker), so the wall times hold the
two calibrations, the cases, the scheduling and the I/O, and not the cluster's start.

Prints one JSON line: cases, wall_1_s, wall_2_s, speedup_2_workers, calibrations (per run),
overhead_fraction = (wall_1_s - calibration time - fixed driver costs - sum of the cases' in-worker
wall times) / sum of the cases' in-worker wall times (the per-case scheduling and I/O overhead on
1 worker: submission, transfer, the driver's atomic write of each case file), fixed_s (the
per-sweep driver costs, paid once whatever the number of cases: spec expansion and resume check,
grouping and submission, the final assembly of results.nc), total_overhead_fraction (everything
but calibration and cases, per case time), case_s (mean in-worker wall time of a case) and the
load average.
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


def timed_sweep(n_workers: int, folder: Path) -> tuple[float, dict, object]:
    from dask.distributed import Client, LocalCluster

    from polypwfs.sweep import run_sweep

    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.wait_for_workers(n_workers)
        t0 = time.perf_counter()
        ds = run_sweep(SPEC, folder / f"out{n_workers}", client, cache=folder / f"cache{n_workers}")
        wall = time.perf_counter() - t0
    return wall, json.loads(ds.attrs["summary"]), ds


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        wall_1, summary_1, ds_1 = timed_sweep(1, Path(tmp))
        wall_2, summary_2, ds_2 = timed_sweep(2, Path(tmp))
    case_total = float(ds_1["case_wall_s"].sum())
    fixed = summary_1["driver_setup_s"] + summary_1["assemble_s"]
    overhead = (wall_1 - summary_1["prepare_s"] - fixed - case_total) / case_total
    total_overhead = (wall_1 - summary_1["prepare_s"] - case_total) / case_total
    return {
        "benchmark": "sweep_scaling",
        "cases": int(ds_1.attrs["n_cases"]),
        "wall_1_s": round(wall_1, 2),
        "wall_2_s": round(wall_2, 2),
        "speedup_2_workers": round(wall_1 / wall_2, 3),
        "calibrations": summary_2["calibrations"],
        "calibrations_1_worker": summary_1["calibrations"],
        "overhead_fraction": round(overhead, 4),
        "fixed_s": round(fixed, 3),
        "total_overhead_fraction": round(total_overhead, 4),
        "case_s": round(case_total / int(ds_1.attrs["n_cases"]), 3),
        "calibration_s": round(summary_1["prepare_s"], 2),
        "failed": summary_1["failed"] + summary_2["failed"],
        "cpus": len(os.sched_getaffinity(0)),
        "loadavg": Path("/proc/loadavg").read_text().split()[:3],
    }


if __name__ == "__main__":
    print(json.dumps(main()))
    sys.stdout.flush()
