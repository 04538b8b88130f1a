"""Process CPU time of each stage of the pyramid kernel, one thread, paper configuration.

Replays :meth:`Pyramid._propagate`'s loop over the row groups of one frame (4 bands, 68
modulation points, pyFFTW when installed) with a timer around each step: the pupil fields, the
x tilt, the row FFTs, the y-tilt and x-mask table, the column FFTs, the mask's y factor, the
inverse FFTs, |.|^2 and the sum over the points. The stages are the kernel's own calls on its
own buffers (kept in step with ``src/polypwfs/wfs/pyramid.py``); the sum of the FFT stages is
the single-thread floor of ``pwfs_frame.py``.

With ``--kernel numba`` (the ``jit`` extra) the elementwise stages are the compiled kernels of
:mod:`polypwfs.wfs.kernels` as ``Pyramid._inverse_compiled`` calls them (no table: the y tilt
and the x mask factor are multiplied on the fly).

Usage: python benchmarks/pwfs_stages.py [--frames 10] [--kernel numpy|numba]
Prints one JSON line: CPU ms per frame per stage, FFT and non-FFT totals, the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from pwfs_frame import paper_pyramid

from polypwfs.wfs import kernels as K


def main(n_frames: int, kernel: str = "numpy") -> dict:
    pyr = paper_pyramid(n_threads=1, kernel=kernel)
    fused = pyr.kernel == "numba"
    opd = np.random.default_rng(0).standard_normal(pyr.pupil.shape) * 50e-9 * pyr.pupil
    pyr.intensities(opd)
    plan = pyr._plan(1)
    m, n_res = pyr.geometry.n_focal, pyr.geometry.n_res
    acc = pyr._workspace(1)["acc"][0]
    cpu: dict[str, float] = {}

    def step(name, fn):
        c = time.process_time()
        fn()
        cpu[name] = cpu.get(name, 0.0) + time.process_time() - c

    load = [os.getloadavg()[0]]
    for _ in range(n_frames):
        fields = None

        def pupil():
            nonlocal fields
            fields = pyr.pupil_fields(opd[None])

        step("pupil_fields", pupil)
        for b, lam, s, e, first in plan[0]:
            k = pyr._kernel(0, e - s)
            if fused:
                step("tilt_x", lambda: K.rows_times(fields[b, lam][None], pyr._tilt_x[s : s + 1], k.rows_in[:, :, :n_res]))
                step("fft_rows", k.rows)
                step("tilt_y_mask_x", lambda: K.outer_times(k.rows_out[0, :, :m], pyr._tilt_y[s:e], pyr._mask_x[s:e],
                                                            k.cols_in[:, :n_res, :]))
                step("fft_columns", k.cols)
                step("mask_y", lambda: K.rows_times(k.cols_out_t[:, :, :m], pyr._mask_y[s:e], k.focal))
                step("fft_inverse", k.inverse)
                step("square_and_sum", lambda: K.square_sum(k.focal.view(pyr._real), acc[b, lam], first))
                continue
            step("tilt_x", lambda: np.multiply(fields[b, lam], pyr._tilt_x[s], out=k.rows_in[0, :, :n_res]))
            step("fft_rows", k.rows)
            step("tilt_y_mask_x", lambda: np.multiply(k.rows_out[:, :, :m], pyr._tilt_mask[s:e], out=k.cols_in[:, :n_res, :]))
            step("fft_columns", k.cols)
            step("mask_y", lambda: np.multiply(k.cols_out_t[:, :, :m], pyr._mask_y[s:e, None, :], out=k.focal))
            step("fft_inverse", k.inverse)

            def square_sum():
                v = k.focal.view(pyr._real)
                np.square(v, out=v)
                target = acc[b, lam]
                if first:
                    np.copyto(target, v[0])
                    rest = v[1:]
                else:
                    rest = v
                for plane in rest:
                    target += plane

            step("square_and_sum", square_sum)
    load.append(os.getloadavg()[0])
    per = {f"{k}_cpu_ms": round(1e3 * v / n_frames, 2) for k, v in cpu.items()}
    fft = sum(v for k, v in cpu.items() if k.startswith("fft"))
    return {
        "benchmark": "pwfs_stages",
        "fft_backend": pyr.fft_backend,
        "kernel": pyr.kernel,
        **per,
        "fft_cpu_ms": round(1e3 * fft / n_frames, 2),
        "non_fft_cpu_ms": round(1e3 * (sum(cpu.values()) - fft) / n_frames, 2),
        "load_average_1min": [round(x, 2) for x in load],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--kernel", default="numpy", help="numpy (default) or numba")
    args = parser.parse_args()
    print(json.dumps(main(args.frames, args.kernel)))
