"""Fixed-seed closed loop for before/after comparisons of a code change (``demo`` preset).

Runs the demo preset 150 frames noise-free (``source.magnitude = None``) and with photon noise,
and writes the Strehl, residual RMS, polychromatic commands and long-exposure PSF to an .npz.
Run it with two versions of the code and compare the files:

    git archive <commit> src | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old/src python benchmarks/loop_agreement.py /tmp/before.npz
    python benchmarks/loop_agreement.py /tmp/after.npz
    python benchmarks/loop_agreement.py --compare /tmp/before.npz /tmp/after.npz
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def run_cases(path: str, n_frames: int = 150) -> None:
    from polypwfs.config import load_preset
    from polypwfs.simulation.loop import build, run

    out = {}
    for key, noisy in (("free", False), ("noisy", True)):
        cfg = load_preset("demo")
        if not noisy:
            cfg = cfg.model_copy(update={"source": cfg.source.model_copy(update={"magnitude": None})})
        res = run(build(cfg), n_frames=n_frames)
        out[f"{key}_strehl"] = res.summary["strehl_k"]
        out[f"{key}_rms_nm"] = res.summary["residual_rms_nm"]
        out[f"{key}_c_poly"] = np.asarray(res.telemetry["c_poly"])
        out[f"{key}_psf"] = res.psf
    np.savez(path, **out)


def compare(a: str, b: str) -> dict:
    x, y = np.load(a), np.load(b)
    rel = {}
    for k in x.files:
        d = np.nanmax(np.abs(x[k] - y[k])) / np.nanmax(np.abs(x[k]))
        rel[k] = float(d)
    return rel


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+")
    parser.add_argument("--compare", action="store_true", help="compare two .npz files")
    args = parser.parse_args()
    if args.compare:
        print(json.dumps({"max_relative_difference": compare(*args.paths)}))
    else:
        run_cases(args.paths[0])
