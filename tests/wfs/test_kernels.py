"""The pyramid's compiled elementwise kernels (the ``jit`` extra) against numpy.

Each kernel is compared with the numpy expression it replaces, on the strided buffers the
pyramid gives it, in both precisions; then whole frames of the pyramid with ``kernel="numba"``
against ``kernel="numpy"`` (with and without numpy's precomputed table), at several
wavelengths, threads, glass dispersion and static PSF offsets. A kernel with a wrong sign, a
swapped factor or a missed point fails by far more than the round-off tolerances here.
"""

import numpy as np
import pytest

from polypwfs.wfs import kernels
from polypwfs.wfs.kernels import resolve_kernel
from polypwfs.wfs.pyramid import Pyramid

pytest.importorskip("numba", reason="the jit extra (Numba) is not installed")

RTOL = {np.complex64: 2e-6, np.complex128: 1e-13}


def crandn(rng, shape, dtype):
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(dtype)


@pytest.mark.parametrize("dtype", [np.complex64, np.complex128])
def test_kernels_equal_numpy_on_strided_lines(dtype):
    rng = np.random.default_rng(3)
    k, n, m, pad = 3, 17, 24, 40
    # lines of m samples inside buffers padded to 40, as the pyramid's FFT buffers are
    a = crandn(rng, (k, n, pad), dtype)[:, :, :m]
    t = crandn(rng, (k, m), dtype)
    out = np.zeros((k, n, pad), dtype)
    kernels.rows_times(a, t, out[:, :, :m])
    np.testing.assert_allclose(out[:, :, :m], a * t[:, None, :], rtol=RTOL[dtype], atol=0)
    assert not out[:, :, m:].any()  # the padding is left alone

    rows = crandn(rng, (n, pad), dtype)[:, :m]
    ty, mx = crandn(rng, (k, n), dtype), crandn(rng, (k, m), dtype)
    out2 = np.zeros((k, pad, m), dtype)  # lines padded along the other axis (cols_in)
    kernels.outer_times(rows, ty, mx, out2[:, :n, :])
    np.testing.assert_allclose(out2[:, :n], rows[None] * ty[:, :, None] * mx[:, None, :], rtol=4 * RTOL[dtype], atol=0)
    assert not out2[:, n:].any()

    real = np.dtype(dtype).type(0).real.dtype
    v = rng.standard_normal((k, n, 2 * m)).astype(real)
    target = rng.standard_normal((n, 2 * m)).astype(real)
    start = target.copy()
    kernels.square_sum(v, target, False)
    expected = start + (v**2).sum(axis=0)  # (with cancellations: compared to its scale)
    np.testing.assert_allclose(target, expected, rtol=0, atol=RTOL[dtype] * np.abs(expected).max())
    kernels.square_sum(v, target, True)
    np.testing.assert_allclose(target, (v**2).sum(axis=0), rtol=RTOL[dtype])


def disc(n):
    x = (np.arange(n) - (n - 1) / 2) / n
    xx, yy = np.meshgrid(x, x)
    return (xx**2 + yy**2 <= 0.25).astype(float), xx, yy


@pytest.mark.parametrize(
    "options",
    [
        {"precision": "single", "n_threads": 2},
        {"precision": "double", "n_threads": 1},
        {"precision": "single", "n_threads": 2, "glass": "N-BK7", "apex_angle": 0.3},
    ],
    ids=["single-2-threads", "double", "glass"],
)
def test_pyramid_frames_equal_numpy(options, monkeypatch):
    pupil, xx, yy = disc(80)
    wavelengths = np.array([0.9e-6, 1.25e-6, 1.65e-6])
    kw = dict(n_pixels=40, modulation=3.0, **options)
    fast = Pyramid(pupil, wavelengths, kernel="numba", **kw)
    assert fast.kernel == "numba" and fast._tilt_mask is None
    table = Pyramid(pupil, wavelengths, kernel="numpy", **kw)
    assert table._tilt_mask is not None
    import polypwfs.wfs.pyramid as pyramid_module

    monkeypatch.setattr(pyramid_module, "MASK_MEMORY_BUDGET", 0)  # numpy's other branch: no table
    no_table = Pyramid(pupil, wavelengths, kernel="numpy", **kw)
    assert no_table._tilt_mask is None
    offsets = np.array([[0.3, -0.2], [0.0, 0.0], [-0.4, 0.25]])  # [lambda/D]: residual dispersion
    rng = np.random.default_rng(0)
    opd = pupil * (rng.standard_normal((2,) + pupil.shape) * 60e-9 + 200e-9 * xx - 80e-9 * yy)
    tol = 1e-5 if options["precision"] == "single" else 1e-12
    for with_offsets in (False, True):
        for pyr in (fast, table, no_table):
            pyr.set_psf_offsets(offsets if with_offsets else np.zeros_like(offsets))
        ref = table.intensities(opd)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(fast.intensities(opd), ref, rtol=0, atol=tol * scale)
        np.testing.assert_allclose(no_table.intensities(opd), ref, rtol=0, atol=tol * scale)
        # and the frame differs from the flat one by far more than that (a kernel that dropped
        # the OPD would fail)
        assert np.abs(ref - table.intensities(np.zeros_like(opd))).max() > 1e3 * tol * scale


def test_resolve_kernel_errors(monkeypatch):
    with pytest.raises(ValueError, match=r"^kernel: must be one of numpy, numba or 'auto', got 'cuda'$"):
        resolve_kernel("cuda")
    monkeypatch.setattr(kernels, "numba_available", lambda: False)
    assert resolve_kernel(None) == "numpy"
    with pytest.raises(ValueError, match=r"kernel: 'numba' is not installed"):
        resolve_kernel("numba")

