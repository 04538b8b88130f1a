"""Planned FFTs of every installed back-end against numpy's DFT (docs/architecture.md)."""

import numpy as np
import pytest

from polypwfs.optics.fourier import FFT_BACKENDS, available_fft_backends, planned_fft, resolve_fft_backend

BACKENDS = available_fft_backends()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("axes", "forward"), [((2,), True), ((1,), True), ((1, 2), False)])
@pytest.mark.parametrize("in_place", [True, False])
def test_planned_fft_is_the_unnormalised_dft(backend, axes, forward, in_place):
    rng = np.random.default_rng(0)
    data = (rng.standard_normal((2, 24, 40)) + 1j * rng.standard_normal((2, 24, 40))).astype(np.complex64)
    source = np.empty_like(data)
    # a transposed (strided) target, as the pyramid's column pass writes
    target = source if in_place else np.empty((2, 40, 24), np.complex64).transpose(0, 2, 1)
    run = planned_fft(source, target, axes, forward=forward, backend=backend)
    source[...] = data  # after planning (FFTW_MEASURE overwrites the arrays)
    run()
    run_again = np.array(target)
    if not in_place:
        np.testing.assert_array_equal(source, data)  # out of place: the input (its padding) stays
        run()
        np.testing.assert_array_equal(target, run_again)
    x = data.astype(np.complex128)
    # forward: sum x exp(-2 pi i jk/n); inverse: sum X exp(+2 pi i jk/n), no 1/n
    expected = np.fft.fftn(x, axes=axes) if forward else np.fft.ifftn(x, axes=axes, norm="forward")
    err = np.abs(run_again - expected).max() / np.abs(expected).max()
    assert err < 1e-6  # single precision round-off (~1e-7)


def test_backend_resolution():
    assert BACKENDS[-1] == "scipy" and set(BACKENDS) <= set(FFT_BACKENDS)
    assert resolve_fft_backend(None) == BACKENDS[0]
    assert resolve_fft_backend("auto") == BACKENDS[0]
    assert resolve_fft_backend("scipy") == "scipy"
    with pytest.raises(ValueError, match="fft_backend: must be one of"):
        resolve_fft_backend("fftpack")
    missing = [b for b in FFT_BACKENDS if b not in BACKENDS]
    for name in missing:
        with pytest.raises(ValueError, match="not installed"):
            resolve_fft_backend(name)
