"""Compiled elementwise steps of the pyramid propagation (optional: the ``jit`` extra, Numba).

Between its FFTs, :meth:`polypwfs.wfs.pyramid.Pyramid._propagate` multiplies each modulation
point's field by its tilts and mask factors and sums ``|.|^2`` over the points. With numpy these
are four passes over memory per point, and one of them reads a precomputed table of 23.5 MB per
frame at the paper's configuration (the y tilt times the x mask factor of each point): about
11 ms of a frame's 40 ms single-thread CPU (``benchmarks/pwfs_stages.py``). The kernels here do
the same arithmetic in one compiled loop per step, on the interleaved (re, im) floats of the
complex buffers (which lets LLVM vectorise them), and form the table's entries on the fly from
its two small factors. Issue #11 part 5 asks for the frame within 1.3x of its transform floor;
``docs/architecture.md`` ("The pyramid's elementwise kernels") gives the measurement and why this
is an optional extra rather than a dependency (Numba with llvmlite is about 210 MB installed).

Every function takes float views (``complex_array.view(real_dtype)``: last axis interleaved
``re, im``), works for float32 and float64, releases the GIL (the pyramid's thread pool runs
them concurrently) and is deterministic (one thread per call, a fixed order of operations). The
results equal numpy's to round-off (``fastmath`` lets LLVM contract a*b + c into fused
multiply-adds): ``tests/wfs/test_kernels.py`` compares them, and the whole pyramid, to the numpy
path.
"""

from __future__ import annotations

import importlib.util

import numpy as np

__all__ = ["KERNELS", "resolve_kernel", "numba_available"]

KERNELS = ("numpy", "numba")
"""The implementations of the pyramid's elementwise steps."""


def numba_available() -> bool:
    """Whether Numba is installed (``pip install polypwfs[jit]``)."""
    return importlib.util.find_spec("numba") is not None


def resolve_kernel(name: str | None) -> str:
    """``"numpy"``, ``"numba"``, or ``None`` / ``"auto"``: Numba when installed, else numpy.

    Raises ValueError naming the allowed values, or saying that Numba is not installed.
    """
    if name is None or name == "auto":
        return "numba" if numba_available() else "numpy"
    if name not in KERNELS:
        raise ValueError(f"kernel: must be one of {', '.join(KERNELS)} or 'auto', got {name!r}")
    if name == "numba" and not numba_available():
        raise ValueError("kernel: 'numba' is not installed (pip install 'polypwfs[jit]'), use 'numpy'")
    return name


_COMPILED: dict[type, dict] = {}


def compiled(real: "type | np.dtype") -> dict:
    """The Numba kernels for ``real`` (float32 or float64), compiled on first use (cached on
    disk by Numba)."""
    kind = np.dtype(real).type
    if kind not in _COMPILED:
        _COMPILED[kind] = _compile(kind)
    return _COMPILED[kind]


def _compile(real: type) -> dict:
    import numba

    jit = numba.njit(nogil=True, fastmath=True, cache=True)
    # Each line of an operand is viewed as interleaved (re, im) floats inside the kernel: a
    # contiguous 1-D view, which LLVM vectorises (a strided 3-D float view would not be).

    @jit
    def rows_times(a, t, out):  # pragma: no cover - compiled
        k, n = out.shape[0], out.shape[1]
        for p in range(k):
            tp = t[p].view(real)
            for i in range(n):
                ai, oi = a[p, i].view(real), out[p, i].view(real)
                for u in range(oi.shape[0] // 2):  # a unit-step loop vectorises, a step-2 one does not
                    j = 2 * u
                    x, y, c, d = ai[j], ai[j + 1], tp[j], tp[j + 1]
                    oi[j] = x * c - y * d
                    oi[j + 1] = x * d + y * c

    @jit
    def outer_times(rows, ty, mx, out):  # pragma: no cover - compiled
        k, n = out.shape[0], out.shape[1]
        for p in range(k):
            mp = mx[p].view(real)
            for i in range(n):
                tr, ti = ty[p, i].real, ty[p, i].imag
                ri, oi = rows[i].view(real), out[p, i].view(real)
                for u in range(oi.shape[0] // 2):
                    j = 2 * u
                    cr = mp[j] * tr - mp[j + 1] * ti
                    ci = mp[j] * ti + mp[j + 1] * tr
                    x, y = ri[j], ri[j + 1]
                    oi[j] = x * cr - y * ci
                    oi[j + 1] = x * ci + y * cr

    @jit
    def square_sum(v, target, first):  # pragma: no cover - compiled
        k, a = v.shape[0], v.shape[1]
        for i in range(a):
            t, w = target[i], v[0, i]
            if first:
                for j in range(t.shape[0]):
                    t[j] = w[j] * w[j]
            else:
                for j in range(t.shape[0]):
                    t[j] += w[j] * w[j]
            for p in range(1, k):
                w = v[p, i]
                for j in range(t.shape[0]):
                    t[j] += w[j] * w[j]

    @jit
    def bin_sum(parts, sps, out):  # pragma: no cover - compiled
        nx, ny, w2 = out.shape[1], out.shape[0], 2 * sps
        row = np.empty(parts[0].shape[1], parts[0].dtype)
        for xi in range(nx):
            row[:] = 0
            for acc in parts:  # a tuple of C-contiguous planes: unit-stride lines
                for j in range(sps):
                    w = acc[xi * sps + j]
                    for q in range(row.shape[0]):
                        row[q] += w[q]
            for yi in range(ny):
                s = row[yi * w2]
                for q in range(1, w2):
                    s += row[yi * w2 + q]
                out[yi, xi] = s

    return {"rows_times": rows_times, "outer_times": outer_times, "square_sum": square_sum, "bin_sum": bin_sum}


def rows_times(a: np.ndarray, t: np.ndarray, out: np.ndarray) -> None:
    """``out[p, i, :] = a[p, i, :] * t[p, :]`` for complex ``a``, ``out`` (k, n, m) and ``t``
    (k, m); every line (last axis) contiguous."""
    compiled(a.real.dtype)["rows_times"](a, t, out)


def outer_times(rows: np.ndarray, ty: np.ndarray, mx: np.ndarray, out: np.ndarray) -> None:
    """``out[p, y, :] = rows[y, :] * (ty[p, y] * mx[p, :])`` for complex ``rows`` (n, m),
    ``ty`` (k, n), ``mx`` (k, m), ``out`` (k, n, m); every line contiguous."""
    compiled(rows.real.dtype)["outer_times"](rows, ty, mx, out)


def square_sum(v: np.ndarray, target: np.ndarray, first: bool) -> None:
    """``target = sum_p v[p]**2`` (``first``) or ``target += sum_p v[p]**2``, real ``v``
    (k, a, b), ``target`` (a, b); every line contiguous."""
    compiled(v.dtype)["square_sum"](v, target, bool(first))


def bin_sum(parts: tuple[np.ndarray, ...], sps: int, out: np.ndarray) -> None:
    """The threads' partial sums of ``|.|^2`` added and binned into detector pixels:
    ``out[y, x] = sum_t sum_{i < sps, j < 2 sps} parts[t][x sps + i, 2 sps y + j]`` (the planes
    are transposed, [x, y], with (re, im) interleaved along y); ``parts`` C-contiguous real
    planes (M, 2M), ``out`` (M / sps, M / sps)."""
    compiled(parts[0].dtype)["bin_sum"](tuple(parts), int(sps), out)
