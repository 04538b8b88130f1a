"""Cost of the three parts of the ``pupil_dispersion`` study (issue #10, items 3 and 3b), to
estimate its full size from pieces that fit in a short session.

Times, in one process, each part at ``--size ci`` and, at ``--size full``, the registration part
with one shift of its six (4 of its 24 pyramids: oversampling 1 and 2, slopes and intensities)
and the super-resolution part. Prints one JSON line per part: wall and CPU seconds
(``time.process_time``, every thread) and the load average when it ended (the machine may be
shared). Run: ``python benchmarks/pupil_dispersion_parts.py``.
"""

from __future__ import annotations

import json
import time

from polypwfs.studies import pupil_dispersion as pd


def timed(label: str, fn, *args, **kwargs) -> None:
    t0, c0 = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)
    print(json.dumps({"part": label, "wall_s": round(time.perf_counter() - t0, 1), "cpu_s": round(time.process_time() - c0, 1),
                      "load_average": open("/proc/loadavg").read().split()[:3]}), flush=True)


if __name__ == "__main__":
    timed("ci glass", pd.glass_part, "ci")
    timed("ci registration", pd.registration_part, "ci")
    timed("ci superresolution", pd.superresolution_part, "ci")
    timed("full registration, shift 0 only (4 of 24 pyramids)", pd.registration_part, "full", shifts=(0.0,))
    timed("full superresolution", pd.superresolution_part, "full")
