"""In-process A/B of the pyramid frame and the MKID frame against an older version of the code.

On a loaded machine wall times of two separate runs do not compare; this times both versions in
one process, interleaved, in process CPU time (``time.process_time``), and prints the minimum
and median per version with the load average. The older version is a source tree exported
from git, imported under another package name:

    git archive <commit> src | tar -x -C /tmp/old
    python benchmarks/kernel_ab.py /tmp/old/src [--rounds 80]

Prints one JSON line per case (pyramid 1 and 2 threads, MKID 108 x 108 and 200 x 200).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

import numpy as np


def _import_old(src: str):
    """The package under ``src`` as ``polypwfs_old`` (its imports are relative)."""
    tmp = tempfile.mkdtemp()
    shutil.copytree(os.path.join(src, "polypwfs"), os.path.join(tmp, "polypwfs_old"))
    sys.path.insert(0, tmp)
    import polypwfs_old.wfs.mkid as old_mkid
    import polypwfs_old.wfs.pyramid as old_pyramid

    return old_pyramid, old_mkid


def _ab(cases: dict, rounds: int, repeat: int = 1) -> dict:
    for fn in cases.values():
        fn()
    t = {k: [] for k in cases}
    names = list(cases)
    for r in range(rounds):
        for k in names if r % 2 else names[::-1]:
            c = time.process_time()
            for _ in range(repeat):
                cases[k]()
            t[k].append(1e3 * (time.process_time() - c) / repeat)
    return {k: {"cpu_ms_min": round(min(v), 2), "cpu_ms_median": round(float(np.median(v)), 2)} for k, v in t.items()}


def main(src: str, rounds: int) -> None:
    from polypwfs.config import DetectorConfig
    from polypwfs.optics.pupil import circular_pupil
    from polypwfs.spectral.bands import resolve_bands
    from polypwfs.wfs import mkid as new_mkid
    from polypwfs.wfs import pyramid as new_pyramid

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from mkid_frame import setup

    old_pyramid, old_mkid = _import_old(src)
    bands = resolve_bands(["Z", "Y", "J", "H"])
    wl = np.array([b.centre_m for b in bands])
    pupil = circular_pupil(200, 10.0)
    opd = np.random.default_rng(0).standard_normal(pupil.shape) * 50e-9 * pupil
    for nt in (1, 2):
        pyr = {k: m.Pyramid(pupil, wl, n_pixels=50, modulation=3.0, precision="single", n_threads=nt)
               for k, m in (("before", old_pyramid), ("after", new_pyramid))}
        load = os.getloadavg()[0]
        res = _ab({k: (lambda p=p: p.intensities(opd)) for k, p in pyr.items()}, rounds)
        print(json.dumps({"case": f"pwfs_frame, {nt} thread(s)", **res, "load_average_1min": [round(load, 2), round(os.getloadavg()[0], 2)]}))
    for size, diameter in ((108, 50), (200, 96)):
        rng = np.random.default_rng(0)
        _, intensity, rates = setup(size, diameter, rng)
        det = {k: m.MKIDArray.from_config(DetectorConfig(kind="mkid", preset="mec"), bands, wl, (size, size), np.random.default_rng(5))
               for k, m in (("before", old_mkid), ("after", new_mkid))}
        load = os.getloadavg()[0]
        res = _ab({k: (lambda d=d: d.frame(intensity, rates, 1 / 500, rng)) for k, d in det.items()}, max(rounds // 2, 1), repeat=10)
        print(json.dumps({"case": f"mkid_frame {size} x {size}", **res, "load_average_1min": [round(load, 2), round(os.getloadavg()[0], 2)]}))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", help="the older version's src/ folder (git archive <commit> src)")
    parser.add_argument("--rounds", type=int, default=80)
    args = parser.parse_args()
    main(args.src, args.rounds)
