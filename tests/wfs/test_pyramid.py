"""The polychromatic modulated pyramid against analytic properties and per-wavelength runs."""

import numpy as np
import pytest

from polypwfs.optics.fourier import available_fft_backends
from polypwfs.wfs.pyramid import Pyramid, PyramidSignal, modulation_point_count


def disc(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = (np.arange(n) - (n - 1) / 2) / n
    xx, yy = np.meshgrid(x, x)
    return (xx**2 + yy**2 <= 0.25).astype(float), xx, yy


BANDS = np.array([0.92e-6, 1.03e-6, 1.25e-6, 1.64e-6])


@pytest.fixture(scope="module")
def poly():
    pupil, xx, yy = disc(100)
    return Pyramid(pupil, BANDS, n_pixels=50, modulation=3.0, precision="double"), xx, yy


def test_modulation_points_follow_one_mirror(poly):
    pyr, _, _ = poly
    # a fixed angle: radius 3 lambda_Z/D scaled as lambda_Z / lambda
    np.testing.assert_allclose(pyr.modulation_radii, 3.0 * BANDS[0] / BANDS)
    assert [modulation_point_count(r) for r in (3.0, 1.0, 0.0)] == [20, 8, 1]
    # independently: one point per lambda/D of the circle's circumference 2 pi r, rounded up to
    # the next multiple of four (OOPAO's rule, docs/pyramid.md), written as an integer search
    def smallest_multiple_of_four_covering(r):
        n = 4
        while n < 2 * np.pi * r:
            n += 4
        return n if r > 0 else 1

    # this sensor's radii (3 lambda/D at 920 nm -> 2.68, 2.21, 1.68 at 1030, 1250, 1640 nm)
    expected = [smallest_multiple_of_four_covering(r) for r in pyr.modulation_radii]
    assert expected == [20, 20, 16, 12]  # CHANGELOG: 20/20/16/12 points at Z/Y/J/H
    assert list(pyr.modulation_counts) == expected
    # and over a range of radii, including exact multiples (2 pi r = 4 k)
    radii = np.concatenate([np.linspace(0.05, 10, 97), 4 * np.arange(1, 6) / (2 * np.pi)])
    assert [modulation_point_count(r) for r in radii] == [smallest_multiple_of_four_covering(r) for r in radii]
    assert pyr.modulation_counts[0] > pyr.modulation_counts[-1]


def test_batched_equals_per_wavelength(poly):
    """One call over every wavelength and modulation point equals four monochromatic sensors."""
    pyr, xx, _ = poly
    rng = np.random.default_rng(3)
    opd = rng.standard_normal(pyr.pupil.shape) * 30e-9 * pyr.pupil
    batched = pyr.intensities(opd)
    for i, wl in enumerate(BANDS):
        mono = Pyramid(
            pyr.pupil,
            [wl],
            n_pixels=50,
            modulation=3.0 * BANDS[0] / wl,
            field_stop=pyr.field_stop * BANDS[0] / wl,
            precision="double",
        )
        np.testing.assert_allclose(batched[i], mono.intensities(opd)[0], rtol=0, atol=1e-10)


def test_flux_conservation(poly):
    """Total detected = focal energy inside the field stop (Parseval), -> 1 without a stop."""
    pyr, _, _ = poly
    total = pyr.reference_intensities.sum(axis=(-2, -1))
    # an Airy pattern keeps ~ 1 - 1/(pi^2 r) of its energy inside +-r lambda/D (square stop
    # slightly more): the stop is +-50 lambda/D at Z and narrower in lambda/D at H
    assert np.all(total < 1.0) and np.all(total > 0.99)
    assert np.all(np.diff(total) < 0)  # narrower stop in lambda/D at longer wavelength
    # compare with the fraction of the focal energy inside the stop, computed independently
    n = 100
    pad = 2000
    field = np.zeros((pad, pad))
    field[:n, :n] = pyr.pupil
    psf = np.abs(np.fft.fft2(field)) ** 2
    psf = np.fft.fftshift(psf) / psf.sum()
    u = (np.arange(pad) - pad // 2) * n / pad  # lambda/D
    for i, wl in enumerate(BANDS):
        half = pyr.field_stop * BANDS[0] / wl
        inside = (np.abs(u) <= half)[:, None] & (np.abs(u) <= half)[None, :]
        assert total[i] == pytest.approx(psf[inside].sum(), abs=2e-4)


def test_flat_wavefront_images_are_symmetric(poly):
    pyr, _, _ = poly
    ref = pyr.reference_intensities
    np.testing.assert_allclose(ref, ref[:, ::-1, :], atol=1e-12)
    np.testing.assert_allclose(ref, ref[:, :, ::-1], atol=1e-12)
    np.testing.assert_allclose(ref, np.swapaxes(ref, 1, 2), atol=1e-12)
    # most of the light lands in the four geometric pupil images
    inside = (ref * pyr.pupil_footprint()).sum(axis=(1, 2)) / ref.sum(axis=(1, 2))
    assert np.all(inside > 0.85)


def _sensitivity(pyr, mode, wl_index=0, a=1e-2):
    """Photon-noise sensitivity s = ||dI / sqrt(I0)|| for 1 rad rms, I0 normalised to 1."""
    wl = pyr.wavelengths[wl_index]
    opd = mode * a * wl / (2 * np.pi)
    ip = pyr.intensities(opd)[wl_index]
    im = pyr.intensities(-opd)[wl_index]
    i0 = pyr.reference_intensities[wl_index]
    di = (ip / ip.sum() - im / im.sum()) / (2 * a)
    i0 = i0 / i0.sum()
    ok = i0 > 1e-6 * i0.max()
    return float(np.sqrt(np.sum(di[ok] ** 2 / i0[ok])))


def test_high_order_sensitivity_is_one():
    """Full-frame photon-noise sensitivity of a modulated PWFS is ~1 above the modulation
    radius (physics_checks.md: s ~ 1.0 at 3 lambda/D), ~0.77 k / r_mod below it."""
    pupil, xx, _ = disc(100)
    pyr = Pyramid(pupil, [0.9e-6], n_pixels=50, modulation=3.0, precision="double")
    for k in (5, 6, 7):
        mode = np.cos(2 * np.pi * k * xx) * pupil
        mode /= np.sqrt(np.mean(mode[pupil > 0] ** 2))
        assert _sensitivity(pyr, mode) == pytest.approx(1.0, abs=0.05)
    low = np.cos(2 * np.pi * 1.5 * xx) * pupil
    low /= np.sqrt(np.mean(low[pupil > 0] ** 2))
    assert _sensitivity(pyr, low) == pytest.approx(0.77 * 1.5 / 3.0, rel=0.15)


def test_linear_range_grows_and_sensitivity_shrinks_with_wavelength(poly):
    """The paper's linearity figure: KL mode 30, amplitudes up to +-400 nm rms, 3 lambda/D at Z."""
    from polypwfs.optics.dm import DeformableMirror
    from polypwfs.optics.modes import kl_basis

    pyr, _, _ = poly
    dm = DeformableMirror(pyr.pupil, 10.0, n_actuators=21)
    mode = kl_basis(dm, 0.16, 25.0, 40).maps(30)  # unit rms over the pupil
    sig = PyramidSignal(pyr, pyr.reference_intensities)
    amps = np.linspace(-400e-9, 400e-9, 17)
    s = sig.compute(pyr.intensities(amps[:, None, None] * mode))  # (n_amp, n_wl, n_sig)
    s_lin = sig.compute(pyr.intensities(np.stack([1e-9 * mode, -1e-9 * mode])))
    column = (s_lin[0] - s_lin[1]) / 2e-9  # (n_wl, n_sig) per metre
    response = np.einsum("awk,wk->aw", s, column) / np.sum(column**2, axis=-1)  # metres
    slope = np.linalg.norm(column, axis=-1)
    assert np.all(np.diff(slope) < 0), "sensitivity per nm must shrink with wavelength"
    # linear range: largest amplitude whose response stays within 10% of linear
    ratio = response[amps > 0] / amps[amps > 0, None]
    linear = np.array([amps[amps > 0][np.flatnonzero(ratio[:, w] > 0.9).max()] for w in range(4)])
    assert np.all(np.diff(linear) >= 0) and linear[-1] > 1.4 * linear[0]
    # the response saturates: at 400 nm the Z-band sensor reads well under the true amplitude
    assert response[-1, 0] < 0.8 * amps[-1] and response[-1, -1] > response[-1, 0]


def test_signals_are_zero_for_flat_and_odd_in_tilt(poly):
    pyr, xx, _ = poly
    tip = 2e-9 * xx * pyr.pupil
    # mirror symmetry of the optics: a tilt and its opposite give mirrored images
    np.testing.assert_allclose(
        pyr.intensities(tip)[:, :, ::-1], pyr.intensities(-tip), rtol=0, atol=1e-12
    )
    for kind in ("intensities", "slopes"):
        sig = PyramidSignal(pyr, pyr.reference_intensities, kind=kind)
        np.testing.assert_allclose(sig.compute(pyr.reference_intensities), 0, atol=1e-15)
        sp = sig.compute(pyr.intensities(tip))
        sm = sig.compute(pyr.intensities(-tip))
        # small tilt: the response is linear, hence odd, to within 1%
        assert np.linalg.norm(sp + sm) < 1e-2 * np.linalg.norm(sp)


def test_single_precision_matches_double(poly):
    pyr, xx, _ = poly
    single = Pyramid(pyr.pupil, BANDS, n_pixels=50, modulation=3.0, precision="single")
    opd = 50e-9 * np.cos(2 * np.pi * 3 * xx) * pyr.pupil
    d = pyr.intensities(opd)
    s = single.intensities(opd)
    assert np.max(np.abs(s - d)) < 1e-5 * d.max()


def test_bad_geometry_is_rejected():
    pupil, _, _ = disc(100)
    with pytest.raises(ValueError, match="multiple of n_pixels"):
        Pyramid(pupil, BANDS, n_pixels=30, modulation=3)
    with pytest.raises(ValueError, match="sorted"):
        Pyramid(pupil, BANDS[::-1], n_pixels=50, modulation=3)
    with pytest.raises(ValueError, match="even"):
        Pyramid(pupil, BANDS, n_pixels=50, modulation=3, pupil_separation=3)


@pytest.mark.parametrize("backend", [b for b in available_fft_backends() if b != "scipy"])
def test_fft_backends_agree_with_scipy(backend):
    """Every FFT library gives scipy.fft's frames to single-precision round-off (1e-5 relative)."""
    pupil, _, _ = disc(64)
    rng = np.random.default_rng(5)
    opd = rng.standard_normal((2,) + pupil.shape) * 60e-9 * pupil
    kwargs = dict(n_pixels=16, modulation=3.0, precision="single")
    reference = Pyramid(pupil, BANDS, fft_backend="scipy", **kwargs).intensities(opd)
    frames = Pyramid(pupil, BANDS, fft_backend=backend, **kwargs).intensities(opd)
    assert np.abs(frames - reference).max() <= 1e-5 * reference.max()


def test_row_groups_share_one_x_position(poly):
    """Points j and n - j of a wavelength sit at the same x and share one row transform."""
    pyr, _, _ = poly
    groups = pyr._row_groups
    sizes = groups[:, 1] - groups[:, 0]
    # n points on a circle: n/2 - 1 pairs plus the two points on the x axis, per wavelength
    assert len(groups) == sum(n // 2 + 1 for n in pyr.modulation_counts)
    assert sizes.max() == 2 and sizes.sum() == pyr.n_propagations
    x = np.cos(pyr.modulation_angles) * pyr.modulation_radii[np.repeat(np.arange(4), pyr.modulation_counts)]
    for s, e in groups:
        np.testing.assert_allclose(x[s:e], x[s], atol=1e-12)
