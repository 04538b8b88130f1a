"""Discrete Fourier transforms between pupil and focal planes.

The matrix Fourier transform (MFT; Soummer et al. 2007, Opt. Express 15, 15935) evaluates the
2-D DFT on an arbitrary centred output grid as two matrix products, F = A_y f A_x^T, so the
focal plane can be sampled at any pitch and extent (a field of view no larger than the physics
needs). All grids here are *centred*: sample ``k`` of ``n`` sits at ``(k - (n - 1) / 2) * pitch``,
so an even grid has no sample at the origin and a centred, symmetric pupil gives a symmetric PSF.

Unnormalised sums; callers normalise. Arrays may carry any leading batch axes.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FFT_BACKENDS",
    "available_fft_backends",
    "centred_coordinates",
    "planned_fft",
    "mft2",
    "mft_matrix",
    "resolve_fft_backend",
]


def centred_coordinates(n: int, pitch: float = 1.0) -> np.ndarray:
    """Centred sample coordinates ``(k - (n - 1)/2) * pitch``, shape ``(n,)``."""
    return (np.arange(n) - (n - 1) / 2.0) * pitch


def mft_matrix(
    n_in: int,
    pitch_in: float,
    n_out: int,
    pitch_out: float,
    *,
    sign: int = -1,
    dtype: type = np.complex128,
) -> np.ndarray:
    """One-dimensional MFT matrix ``A[k, j] = exp(sign 2 pi i u_k x_j)``, shape ``(n_out, n_in)``.

    ``x_j`` are the centred input coordinates (pitch ``pitch_in``) and ``u_k`` the centred output
    coordinates (pitch ``pitch_out``), in reciprocal units (e.g. x in pupil diameters and u in
    lambda/D, or x in metres and u in cycles/m).
    """
    x = centred_coordinates(n_in, pitch_in)
    u = centred_coordinates(n_out, pitch_out)
    return np.exp(sign * 2j * np.pi * np.outer(u, x)).astype(dtype)


def mft2(field: np.ndarray, a_y: np.ndarray, a_x: np.ndarray) -> np.ndarray:
    """Two-dimensional MFT ``A_y @ field @ A_x.T`` over the last two axes.

    Parameters
    ----------
    field : ndarray, shape (..., n_y, n_x)
    a_y : ndarray, shape (m_y, n_y)
    a_x : ndarray, shape (m_x, n_x)

    Returns
    -------
    ndarray, shape (..., m_y, m_x)
    """
    return a_y @ field @ a_x.T


# ---------------------------------------------------------------------- FFT back-ends
FFT_BACKENDS = ("pyfftw", "ducc0", "mkl_fft", "scipy")
"""Back-ends of :func:`planned_fft`, in the order ``backend=None`` prefers them when installed
(fastest first on the measurements of docs/architecture.md; scipy.fft, always there, last)."""


def available_fft_backends() -> tuple[str, ...]:
    """The back-ends of :data:`FFT_BACKENDS` that can be imported here, preferred first."""
    import importlib.util

    return tuple(name for name in FFT_BACKENDS if name == "scipy" or importlib.util.find_spec(name) is not None)


def resolve_fft_backend(name: str | None) -> str:
    """The back-end to use: ``name`` itself, or the preferred installed one for ``None``/``"auto"``.

    Raises ``ValueError`` (one line) for an unknown or uninstalled back-end.
    """
    available = available_fft_backends()
    if name is None or name == "auto":
        return available[0]
    if name not in FFT_BACKENDS:
        raise ValueError(f"fft_backend: must be one of {', '.join(FFT_BACKENDS)} or 'auto', got {name!r}")
    if name not in available:
        raise ValueError(f"fft_backend: {name!r} is not installed (installed: {', '.join(available)})")
    return name


def planned_fft(source: np.ndarray, target: np.ndarray, axes: tuple[int, ...], *, forward: bool, backend: str = "scipy"):
    """A planned, unnormalised complex FFT of ``source`` over ``axes`` into ``target``, single-threaded.

    ``forward=True``: ``X_k = sum_j x_j exp(-2 pi i j k / n)``; ``forward=False``: the same with
    ``+i`` and no ``1/n`` (numpy's ``norm="forward"`` inverse). ``target`` is ``source`` (in place)
    or an array of the same shape and dtype that does not overlap it; an out-of-place transform
    leaves ``source`` unchanged, so zero padding written into it once stays. The transform is
    planned once for these arrays (shape, strides and memory): call the returned function to
    transform whatever ``source`` holds at that moment. Each call runs on the calling thread and
    releases the GIL, so several plans run in parallel on a caller's thread pool.

    pyFFTW plans with ``FFTW_MEASURE``, which overwrites both arrays while planning: plan before
    filling them. All back-ends give the same transform to round-off (tests/optics/test_fourier.py).

    Parameters
    ----------
    source, target : ndarray, complex, same shape
    axes : tuple of int
        Axes transformed (one axis: a batch of 1-D transforms; two: 2-D transforms).
    forward : bool
    backend : str
        One of :data:`FFT_BACKENDS` (see :func:`resolve_fft_backend`).

    Returns
    -------
    callable
        ``run() -> None``.
    """
    axes = tuple(int(a) for a in axes)
    in_place = source is target
    if not in_place and (source.shape != target.shape or source.dtype != target.dtype):
        raise ValueError(f"planned_fft: target {target.shape} {target.dtype} must match source {source.shape} {source.dtype}")
    if backend == "pyfftw":
        import pyfftw

        # without FFTW_DESTROY_INPUT an out-of-place complex transform preserves its input
        plan = pyfftw.FFTW(
            source, target, axes=axes, direction="FFTW_FORWARD" if forward else "FFTW_BACKWARD",
            flags=("FFTW_MEASURE",), threads=1,
        )
        return plan.execute  # execute() never normalises
    if backend == "ducc0":
        import ducc0

        c2c = ducc0.fft.c2c
        return lambda: c2c(source, axes=axes, forward=forward, inorm=0, out=target, nthreads=1)
    if backend == "mkl_fft":
        import mkl_fft

        if forward and len(axes) == 1:  # its fftn over one axis is 50x slower than fft
            return lambda: mkl_fft.fft(source, axis=axes[0], out=target)
        if forward:
            return lambda: mkl_fft.fftn(source, axes=axes, out=target)
        # mkl_fft 2.3.2 scales ifftn(norm="forward") wrongly (by 2 instead of 1): undo its 1/N instead
        n = float(np.prod([source.shape[a] for a in axes]))

        def run_mkl() -> None:
            mkl_fft.ifftn(source, axes=axes, out=target)
            np.multiply(target, n, out=target)

        return run_mkl
    if backend == "scipy":
        import scipy.fft as sfft

        fn = sfft.fftn if forward else sfft.ifftn
        norm = "backward" if forward else "forward"

        def run_scipy() -> None:
            out = fn(source, axes=axes, norm=norm, overwrite_x=in_place, workers=1)
            if not (in_place and np.shares_memory(out, target)):
                target[...] = out  # pocketfft has no output argument

        return run_scipy
    raise ValueError(f"fft_backend: must be one of {', '.join(FFT_BACKENDS)}, got {backend!r}")
