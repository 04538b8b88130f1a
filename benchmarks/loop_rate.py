"""Closed-loop rate and one-off costs at the paper's configuration.

keck2-paper preset: 10 m, 200 x 200 pupil, 50 px per pupil image, Z+Y+J+H, modulation 3 lambda/D
at Z, 51 x 51 actuators, 500 KL modes, 500 Hz, 2-frame delay, noise-free, single precision.

Prints one JSON line: frames_per_s (closed loop, every frame fully simulated: atmosphere, DM,
4-band pyramid, detector, reconstruction, telemetry, PSF/PSD every 5th frame), calibration_s
(push-pull of 500 modes x 4 bands), kl_s (the KL basis), peak_rss_mib (whole process).

Usage: ``python benchmarks/loop_rate.py [FRAMES] [--wavelengths-per-band N]``. By default each band
is sampled as the preset says (wide bands such as H at 3 wavelengths, paper Sec. 4.5 / issue #8
item 6: 6 simulated wavelengths); ``--wavelengths-per-band 1`` simulates each band at its centre,
the configuration on which issue #11 measured "16 frames/s today".
"""

from __future__ import annotations

import argparse
import json
import resource
import time

from polypwfs.config import load_preset
from polypwfs.simulation.loop import build, run


def main(n_frames: int = 300, wavelengths_per_band: int | None = None) -> dict:
    cfg = load_preset("keck2-paper")
    if wavelengths_per_band is not None:
        cfg = cfg.updated(**{"pyramid.wavelengths_per_band": wavelengths_per_band})
    t0 = time.perf_counter()
    system = build(cfg)
    build_s = time.perf_counter() - t0
    result = run(system, n_frames=n_frames)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    return {
        "benchmark": "loop_rate",
        "preset": cfg.name,
        "bands": list(system.band_names),
        "modes": system.n_modes,
        "wavelengths": int(system.sensor.pyramid.n_wavelengths),
        "fft_backend": system.sensor.pyramid.fft_backend,
        "kernel": system.sensor.pyramid.kernel,
        "frames": n_frames,
        "frames_per_s": round(result.summary["frames_per_s"], 2),
        "calibration_s": round(system.timings["calibration_s"], 2),
        "kl_s": round(system.timings["kl_basis_s"], 2),
        "build_s": round(build_s, 2),
        "peak_rss_mib": round(peak, 1),
        "paper_run_4s_at_500Hz_min": round(2000 / result.summary["frames_per_s"] / 60, 2),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("frames", type=int, nargs="?", default=300)
    parser.add_argument("--wavelengths-per-band", type=int, default=None)
    args = parser.parse_args()
    print(json.dumps(main(args.frames, args.wavelengths_per_band)))
