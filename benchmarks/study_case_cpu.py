"""CPU seconds per case of a finished (or partly finished) study, from its committed case files.

Every case file of a sweep records the timings of its run (attribute ``timings``: the worker's
process CPU of the loop frames, ``frames_cpu_s``, and of the whole case, ``cpu_s``; the start
time in seconds since the epoch). This prints, per sensor of the study's zip axis (or ``all``),
the number of cases and the median / min / max of ``frames_cpu_s``; with ``--split-at`` it
separates the cases that started before and after a moment (a code change between two resumed
calls, e.g. the PSF-gain cache of commit 5bc98c8: ``--split-at 2026-12-18T07:50``).

Usage: ``python benchmarks/study_case_cpu.py docs/results/limiting_magnitude [--split-at ISO]``.
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import datetime as dt
import glob
import json
import statistics
from pathlib import Path

import xarray as xr


def main(study_dir: Path, split_at: str | None = None) -> dict:
    cut = None
    if split_at is not None:
        cut = dt.datetime.fromisoformat(split_at).replace(tzinfo=dt.timezone.utc).timestamp()
    groups: dict[str, list[float]] = {}
    for path in sorted(glob.glob(str(study_dir / "cases" / "*.nc"))):
        with xr.open_dataset(path) as ds:
            if int(ds["status"]) != 0:
                continue
            coords, timings = json.loads(ds.attrs["coords"]), json.loads(ds.attrs["timings"])
        bands = coords.get("pyramid.bands")
        key = "+".join(bands) if isinstance(bands, list) else "all"
        if cut is not None:
            key += " before" if timings["start"] < cut else " after"
        groups.setdefault(key, []).append(float(timings["frames_cpu_s"]))
    out = {"benchmark": "study_case_cpu", "study": study_dir.name, "split_at_utc": split_at}
    for key in sorted(groups):
        v = groups[key]
        out[key] = {"cases": len(v), "median_frames_cpu_s": round(statistics.median(v), 1),
                    "min": round(min(v), 1), "max": round(max(v), 1)}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study_dir", type=Path)
    ap.add_argument("--split-at", default=None, help="ISO time (UTC), e.g. 2026-12-18T07:50")
    a = ap.parse_args()
    print(json.dumps(main(a.study_dir, a.split_at)))
