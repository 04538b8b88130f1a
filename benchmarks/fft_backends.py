"""The pyramid's transforms with each FFT library (issue #11, part 5).

Paper configuration (200 x 200 pupil, 50 px per pupil image, 2 samples per pixel, Z+Y+J+H,
modulation 3 lambda/D at Z: 68 modulation points in 38 row groups, single precision). For every
library of ``polypwfs.optics.fourier.FFT_BACKENDS`` that is installed, on the pyramid's own
planned buffers (``Pyramid(..., fft_backend=name, n_threads=n)``):

- ``inverse_68``: the frame's 68 inverse 2-D FFTs of 216 x 216 (the figure of issue #11);
- ``floor``: every FFT of the frame (``benchmarks/pwfs_frame.py::floor_of``): per row group 200
  row FFTs of length 432, per point 216 column FFTs of length 432 and one 216 x 216 inverse;
- ``frame``: ``intensities(opd)``, the whole frame;

with 1 and 2 threads (the pyramid's pool deals the row groups to its threads, each running one
single-threaded transform at a time). Libraries are timed in interleaved rounds in one process;
the minimum over rounds is reported (the machine is shared), with the load average. MKL's own
threads are limited to 1 (threadpoolctl): the pool provides the parallelism.

Prints one JSON line: ``{"ms": {backend: {figure_nt: ms}}, "load_average_1min": [...], ...}``.
Run: ``python benchmarks/fft_backends.py [rounds]``.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np
from threadpoolctl import threadpool_limits

from polypwfs.optics.fourier import available_fft_backends

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pwfs_frame import floor_of, paper_pyramid, timed  # noqa: E402


def inverse_of(pyr):
    """The frame's inverse FFTs only."""
    plan = pyr._plan(1)
    kernels = [[pyr._kernel(t, e - s) for _, _, s, e, _ in plan[t]] for t in range(len(plan))]

    def work(t: int, _items) -> None:
        for kern in kernels[t]:
            kern.inverse()

    return lambda: pyr._map(work, len(plan))


def main(rounds: int = 15) -> dict:
    backends = available_fft_backends()
    cases = {}
    for name in backends:
        for n in (1, 2):
            pyr = paper_pyramid(fft_backend=name, n_threads=n)
            assert pyr.n_propagations == 68
            opd = np.random.default_rng(0).standard_normal(pyr.pupil.shape) * 50e-9 * pyr.pupil
            cases[(name, f"inverse_68_{n}t")] = inverse_of(pyr)
            cases[(name, f"floor_{n}t")] = floor_of(pyr)
            cases[(name, f"frame_{n}t")] = lambda pyr=pyr, opd=opd: pyr.intensities(opd)
    load = [os.getloadavg()[0]]
    with threadpool_limits(limits=1):
        best = timed(cases, rounds)
    load.append(os.getloadavg()[0])
    ms = {name: {fig: round(best[(n, fig)][0], 2) for (n, fig) in best if n == name} for name in backends}
    cpu = {name: {fig: round(best[(n, fig)][2], 2) for (n, fig) in best if n == name} for name in backends}
    return {
        "benchmark": "fft_backends",
        "config": "68 points (38 row groups): rows 200 x 432, columns 216 x 432, inverse 216 x 216, complex64",
        "statistic": f"min over {rounds} interleaved rounds (wall; cpu_ms: process CPU time)",
        "ms": ms,
        "cpu_ms": cpu,
        "load_average_1min": [round(x, 2) for x in load],
        "cpu_count": os.cpu_count(),
    }


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]) if len(sys.argv) > 1 else 15)))
