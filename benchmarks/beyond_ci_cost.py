"""Cost of each study beyond the paper (issue #10) at ``--size ci``: what it adds to
``polypwfs reproduce --size ci``.

Each study of :data:`polypwfs.reproduce.BEYOND` (or those named) is called in turn as the
reproduction calls it, ``get_study(NAME)(OUT / NAME, size)``, in one process; printed per study
as one JSON line: wall time, CPU time of the process (``time.process_time``: every thread, the
pyramid's pool included) and the load average when it ended (the machine may be shared).

Run: ``python benchmarks/beyond_ci_cost.py OUT [NAME,NAME,...] [--size ci|full]``. A study whose
folder already holds its headline returns at once (resume): give a fresh ``OUT``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from polypwfs.reproduce import BEYOND
from polypwfs.studies import get_study


def main(argv: list[str]) -> None:
    size = "ci"
    if "--size" in argv:
        i = argv.index("--size")
        size = argv[i + 1]
        del argv[i : i + 2]
    if not argv:
        sys.exit("usage: python benchmarks/beyond_ci_cost.py OUT [NAME,...] [--size ci|full]")
    out = Path(argv[0])
    names = argv[1].split(",") if len(argv) > 1 else list(BEYOND)
    for name in names:
        t0, c0 = time.perf_counter(), time.process_time()
        get_study(name)(out / name, size=size)
        print(json.dumps({"study": name, "size": size, "wall_s": round(time.perf_counter() - t0, 1),
                          "cpu_s": round(time.process_time() - c0, 1),
                          "load_average": open("/proc/loadavg").read().split()[:3]}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
