"""Process CPU time per closed-loop frame, stage by stage, at the paper configuration.

keck2-paper (500 modes x 4 bands). The push-pull calibration is replaced by a random matrix of
the right shape (the stages' costs do not depend on its values, and the build then fits in a
minute or two on a loaded host); 5 frames of warm-up, then ``--frames`` frames with the PSF and
PSD accumulated every ``run.psf_every`` frames from the first. Each stage is timed with
``time.process_time`` around its call (the pyramid's pool threads included), so the figures
compare on a loaded machine where wall times do not; this is a profile, not ``loop_rate.py``.

Usage: python benchmarks/loop_stages.py [--wavelengths-per-band N] [--frames 50]
Prints one JSON line: ms of CPU per frame per stage, the total, and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from threadpoolctl import threadpool_limits

import polypwfs.simulation.loop as loop_module
from polypwfs.config import load_preset


def _random_push_pull(measure, maps, amplitude, progress=None):
    probe = measure(maps[:1] * 0)  # (1, n_band, n_signal)
    return np.random.default_rng(0).standard_normal((probe.shape[1], probe.shape[2], maps.shape[0])) * 1e-3


def main(wavelengths_per_band: int | None, n_frames: int) -> dict:
    loop_module.push_pull = _random_push_pull
    cfg = load_preset("keck2-paper")
    if wavelengths_per_band is not None:
        cfg = cfg.model_copy(update={"pyramid": cfg.pyramid.model_copy(update={"wavelengths_per_band": wavelengths_per_band})})
    system = loop_module.build(cfg)
    loop = loop_module.ClosedLoop(system, n_frames + 5)
    loop.settle = 0
    cpu: dict[str, float] = {}

    def timed(obj, name, label):
        fn = getattr(obj, name)

        def wrapper(*args, **kwargs):
            c = time.process_time()
            out = fn(*args, **kwargs)
            cpu[label] = cpu.get(label, 0.0) + time.process_time() - c
            return out

        setattr(obj, name, wrapper)

    timed(system.atmosphere, "advance", "atmosphere_advance")
    timed(system.atmosphere, "opd", "atmosphere_opd")
    timed(system.sensor.pyramid, "intensities", "pyramid")
    timed(system.sensor, "measure", "sensor_measure_incl_pyramid")
    timed(loop.psf, "add", "psf_add")
    timed(loop_module, "residual_psd_2d", "psd")
    load = [os.getloadavg()[0]]
    with threadpool_limits(limits=loop_module.BLAS_THREADS, user_api="blas"):
        for _ in range(5):
            loop.step()
        cpu.clear()
        c0 = time.process_time()
        for _ in range(n_frames):
            loop.step()
        total = time.process_time() - c0
    load.append(os.getloadavg()[0])
    per_frame = {f"{k}_cpu_ms": round(1e3 * v / n_frames, 2) for k, v in cpu.items()}
    return {
        "benchmark": "loop_stages",
        "wavelengths": int(system.sensor.pyramid.n_wavelengths),
        "frames": n_frames,
        **per_frame,
        "other_cpu_ms": round(1e3 * (total - sum(v for k, v in cpu.items() if k != "pyramid")) / n_frames, 2),
        "total_cpu_ms": round(1e3 * total / n_frames, 2),
        "load_average_1min": [round(x, 2) for x in load],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wavelengths-per-band", type=int, default=None)
    parser.add_argument("--frames", type=int, default=50)
    args = parser.parse_args()
    print(json.dumps(main(args.wavelengths_per_band, args.frames)))
