"""One polychromatic PWFS frame at the paper's configuration, and the floor of its transforms.

Configuration: 200 x 200 pupil, 50 x 50 pixels per pupil image, Z+Y+J+H, modulation 3 lambda/D
at Z (20, 20, 16 and 12 modulation points), single precision, all cores, the default FFT
library (pyFFTW when installed, else scipy.fft; ``--backend NAME`` picks one) and the default
elementwise kernel (Numba when the ``jit`` extra is installed, else numpy; ``--kernel NAME``).

``floor_ms`` is the time of the bare FFTs the frame runs, with the same library, on the same
planned buffers and threads: per row group (the points of one wavelength at the same x) the
``n_res`` row transforms of length ``n_fft`` of the pruned zero-padded forward DFT, and per
point ``M`` column transforms of length ``n_fft`` and one ``M x M`` inverse FFT.
``ratio_to_floor`` = frame / floor. Frame and floor are timed in interleaved rounds; the
minimum (the machine is shared) and the median are reported with the load average.

Prints one JSON line: frame_ms, floor_ms, ratio_to_floor (+ details).
Run: ``python benchmarks/pwfs_frame.py [--backend NAME] [--kernel numpy|numba] [--rounds N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from polypwfs.optics.pupil import circular_pupil
from polypwfs.spectral.bands import resolve_bands
from polypwfs.wfs.pyramid import Pyramid


def paper_pyramid(**kwargs) -> Pyramid:
    """The paper's 4-band pyramid (200 px pupil, 50 px per image, 3 lambda_Z/D modulation)."""
    pupil = circular_pupil(200, 10.0)
    wavelengths = np.array([b.centre_m for b in resolve_bands(["Z", "Y", "J", "H"])])
    return Pyramid(pupil, wavelengths, n_pixels=50, modulation=3.0, precision="single", **kwargs)


def floor_of(pyr: Pyramid):
    """The bare transforms of one frame of ``pyr`` (its plan, buffers and threads)."""
    plan = pyr._plan(1)
    kernels = [[pyr._kernel(t, e - s) for _, _, s, e, _ in plan[t]] for t in range(len(plan))]

    def work(t: int, _items) -> None:
        for kern in kernels[t]:
            kern.rows()
            kern.cols()
            kern.inverse()

    return lambda: pyr._map(work, len(plan))


def timed(cases: dict, rounds: int) -> dict:
    """``{name: (min_ms, median_ms, min_cpu_ms)}`` over interleaved rounds, after a warm-up call.

    ``min_cpu_ms`` is the process CPU time (all threads) of the fastest round: on a loaded
    machine it does not count the time the threads wait for a core.
    """
    for fn in cases.values():
        fn()
    times = {name: [] for name in cases}
    cpu = {name: [] for name in cases}
    for _ in range(rounds):
        for name, fn in cases.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - t0))
            cpu[name].append(1e3 * (time.process_time() - c0))
    return {name: (min(t), float(np.median(t)), min(cpu[name])) for name, t in times.items()}


def main(backend: str | None = None, rounds: int = 60, kernel: str | None = None) -> dict:
    pyr = paper_pyramid(fft_backend=backend, kernel=kernel)
    opd = np.random.default_rng(0).standard_normal(pyr.pupil.shape) * 50e-9 * pyr.pupil
    load = [os.getloadavg()[0]]
    t = timed({"frame": lambda: pyr.intensities(opd), "floor": floor_of(pyr)}, rounds)
    load.append(os.getloadavg()[0])
    return {
        "benchmark": "pwfs_frame",
        "fft_backend": pyr.fft_backend,
        "kernel": pyr.kernel,
        "bands": ["Z", "Y", "J", "H"],
        "modulation_points": pyr.modulation_counts.tolist(),
        "row_groups": len(pyr._row_groups),
        "focal_samples": pyr.geometry.n_focal,
        "field_stop_lambda_over_d_at_Z": pyr.field_stop,
        "threads": pyr._n_threads,
        "cpu_count": os.cpu_count(),
        "frame_ms": round(t["frame"][0], 2),
        "floor_ms": round(t["floor"][0], 2),
        "ratio_to_floor": round(t["frame"][0] / t["floor"][0], 3),
        "frame_cpu_ms": round(t["frame"][2], 2),
        "floor_cpu_ms": round(t["floor"][2], 2),
        "ratio_to_floor_cpu": round(t["frame"][2] / t["floor"][2], 3),
        "frame_median_ms": round(t["frame"][1], 2),
        "floor_median_ms": round(t["floor"][1], 2),
        "statistic": f"min (and median) over {rounds} interleaved rounds",
        "load_average_1min": [round(x, 2) for x in load],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default=None, help="FFT library (default: the fastest installed)")
    parser.add_argument("--kernel", default=None, help="elementwise kernel, numpy or numba (default: numba when installed)")
    parser.add_argument("--rounds", type=int, default=60)
    args = parser.parse_args()
    print(json.dumps(main(args.backend, args.rounds, args.kernel)))
