"""PSF, Strehl, Marechal, long-exposure PSF, residual PSD and the Roddier PSF from a PSD."""

import numpy as np
import pytest

from polypwfs.optics.fourier import centred_coordinates
from polypwfs.optics.psf import (
    LongExposurePSF,
    focal_samples,
    marechal_strehl,
    opd_rms,
    psf,
    psf_from_psd,
    residual_psd,
    residual_psd_2d,
    strehl_ratio,
)
from polypwfs.optics.pupil import circular_pupil

VK_C = 0.022896  # W(f) = c r0^(-5/3) (f^2 + L0^-2)^(-11/6)  [rad^2 m^2 at 500 nm]


def _vk_psd(f, r0, L0):
    return VK_C * r0 ** (-5 / 3) * (f**2 + L0**-2) ** (-11 / 6)


def _screens_from_psd(rng, psd_unshifted, df, n_pairs):
    """2 n_pairs periodic Gaussian screens with the given PSD (FFT layout) [rad]."""
    n = psd_unshifted.shape[-1]
    noise = rng.standard_normal((n_pairs, n, n)) + 1j * rng.standard_normal((n_pairs, n, n))
    z = np.fft.ifft2(noise * np.sqrt(psd_unshifted) * df) * n * n
    return np.concatenate([z.real, z.imag])


def test_diffraction_limited_psf_is_one_on_axis_and_conserves_energy():
    n, os_ = 64, 2
    pupil = circular_pupil(n, 8.0)
    flat = psf(pupil, np.zeros((n, n)), 1.65e-6, oversampling=os_)
    n_out = focal_samples(n, os_)
    assert flat.shape == (n_out, n_out) and n_out % 2 == 1
    assert flat[n_out // 2, n_out // 2] == pytest.approx(1.0, rel=1e-13)
    assert strehl_ratio(flat) == pytest.approx(1.0, rel=1e-13)
    # Parseval over one period (n os samples) of the full field: N^2 sum P^2 / (sum P)^2 = D^2/A
    expected = n**2 * np.sum(pupil**2) / np.sum(pupil) ** 2
    assert flat[:-1, :-1].sum() / os_**2 == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(4 / np.pi, rel=0.01)  # binary disc limit
    # an aberration redistributes but conserves the energy
    rng = np.random.default_rng(5)
    opd = rng.standard_normal((n, n)) * 200e-9
    aberrated = psf(pupil, opd, 1.65e-6, oversampling=os_)
    assert aberrated[:-1, :-1].sum() / os_**2 == pytest.approx(expected, rel=1e-12)
    assert strehl_ratio(aberrated) < 0.6


def test_airy_first_zero_at_1_22_lambda_over_d():
    n = 128
    pupil = circular_pupil(n, 4.0)
    os_ = 50  # 0.02 lambda/D per sample over +-2 lambda/D
    profile = psf(pupil, np.zeros((n, n)), 1e-6, oversampling=os_, n_lambda_over_d=4.0)
    c = profile.shape[0] // 2
    cut = profile[c, c:]
    u = np.arange(cut.size) / os_
    k = np.argmin(np.where((u > 1.0) & (u < 1.45), cut, np.inf))
    # parabola through the three samples around the minimum
    a, b, _ = np.polyfit(u[k - 1 : k + 2], cut[k - 1 : k + 2], 2)
    assert -b / (2 * a) == pytest.approx(1.2197, abs=0.005)
    assert cut[k] < 1e-4
    # first ring peak 0.0175 of the central peak at 1.635 lambda/D
    ring = np.argmax(np.where((u > 1.4) & (u < 1.9), cut, 0))
    assert cut[ring] == pytest.approx(0.0175, rel=0.02)


def test_tilt_moves_the_peak_without_losing_strehl():
    # OPD = alpha x puts the image at u = alpha D / lambda [lambda/D] towards +x (axis -1)
    n, d, lam = 64, 8.0, 2.2e-6
    pupil = circular_pupil(n, d)
    x = centred_coordinates(n, d / n)
    alpha = 1.5 * lam / d  # 1.5 lambda/D = 3 samples at Nyquist
    image = psf(pupil, np.broadcast_to(alpha * x, (n, n)), lam, oversampling=2, n_lambda_over_d=16)
    c = image.shape[0] // 2
    iy, ix = np.unravel_index(np.argmax(image), image.shape)
    assert (iy - c, ix - c) == (0, 3)
    assert strehl_ratio(image) == pytest.approx(1.0, rel=1e-12)
    assert image[c, c] < 0.2  # the on-axis value would not be the Strehl ratio


def test_strehl_matches_marechal_for_small_aberrations():
    assert marechal_strehl(250e-9, 2.2e-6) == pytest.approx(0.601, abs=5e-4)  # physics_checks.md
    n = 96
    pupil = circular_pupil(n, 8.0)
    rng = np.random.default_rng(11)
    # a smooth random high-order aberration (many independent cells): S ~ exp(-sigma^2)
    spectrum = np.fft.fft2(rng.standard_normal((n, n)))
    f = np.fft.fftfreq(n)
    smooth = np.fft.ifft2(spectrum * (np.hypot(f[:, None], f[None, :]) < 0.15)).real
    for rms_nm, lam, tol in ((30.0, 1.65e-6, 1e-3), (250.0, 2.2e-6, 0.01)):
        opd = smooth * rms_nm * 1e-9 / opd_rms(smooth, pupil)
        assert opd_rms(opd, pupil) == pytest.approx(rms_nm * 1e-9, rel=1e-12)
        s = strehl_ratio(psf(pupil, opd, lam, n_lambda_over_d=8))
        assert s == pytest.approx(marechal_strehl(rms_nm * 1e-9, lam), abs=tol)


def test_opd_rms_of_a_tilt_is_radius_over_two():
    # OPD = a x over a disc of radius R: rms = a R / 2, piston removed
    n, d = 128, 8.0
    pupil = circular_pupil(n, d)
    x = centred_coordinates(n, d / n)
    opd = 1e-7 * x[None, :] / (d / 2) + 3e-7
    assert opd_rms(np.broadcast_to(opd, (n, n)), pupil) == pytest.approx(0.5e-7, rel=1e-3)


def test_batched_and_polychromatic_psfs():
    n = 32
    pupil = circular_pupil(n, 4.0)
    rng = np.random.default_rng(2)
    opd = rng.standard_normal((3, n, n)) * 50e-9
    wavelengths = np.array([1.0e-6, 2.0e-6, 4.0e-6])
    batch = psf(pupil, opd, wavelengths, n_lambda_over_d=8)
    for i in range(3):
        np.testing.assert_allclose(batch[i], psf(pupil, opd[i], wavelengths[i], n_lambda_over_d=8), atol=1e-14)
    # in lambda/D units a PSF depends on OPD / lambda only
    np.testing.assert_allclose(
        psf(pupil, 2 * opd[0], 2e-6, n_lambda_over_d=8), psf(pupil, opd[0], 1e-6, n_lambda_over_d=8), atol=1e-13
    )
    single = psf(pupil, opd.astype(np.float32), wavelengths, n_lambda_over_d=8)
    assert single.dtype == np.float32
    np.testing.assert_allclose(single, batch, atol=2e-6)


def test_long_exposure_accumulator_averages_frames():
    n = 32
    pupil = circular_pupil(n, 4.0)
    rng = np.random.default_rng(4)
    opd = rng.standard_normal((6, n, n)) * 80e-9
    acc = LongExposurePSF(pupil, 1.65e-6, 4.0, n_lambda_over_d=10)
    acc.add(opd[:2])
    for frame in opd[2:]:
        acc.add(frame)
    assert acc.n_frames == 6
    expected = psf(pupil, opd, 1.65e-6, n_lambda_over_d=10).mean(axis=0)
    np.testing.assert_allclose(acc.mean(), expected, atol=1e-14)
    assert acc.strehl() == pytest.approx(expected.max())
    poly = LongExposurePSF(pupil, [1.2e-6, 2.2e-6], 4.0, n_lambda_over_d=10)
    poly.add(opd)
    assert poly.strehl()[0] < poly.strehl()[1]  # shorter wavelength, more phase
    np.testing.assert_allclose(poly.mean()[1], psf(pupil, opd, 2.2e-6, n_lambda_over_d=10).mean(axis=0), atol=1e-14)
    # angular sampling: lambda / (D oversampling), 2.2 um on 4 m at Nyquist = 56.7 mas
    theta = poly.focal_coordinates()[1]
    assert theta[1] - theta[0] == pytest.approx(2.2e-6 / 4.0 / 2)
    assert theta[poly.n_out // 2] == 0.0
    acc.reset()
    with pytest.raises(ValueError):
        acc.mean()


def test_roddier_psf_without_turbulence_is_the_telescope_psf():
    n, d = 48, 8.0
    pupil = circular_pupil(n, d, 1.5, n_spiders=4, spider_width=0.2)
    f = centred_coordinates(97, 1 / (2 * d))
    from_psd = psf_from_psd(np.zeros((97, 97)), f, pupil, d, oversampling=3, n_lambda_over_d=12)
    direct = psf(pupil, np.zeros((n, n)), 1e-6, oversampling=3, n_lambda_over_d=12)
    np.testing.assert_allclose(from_psd, direct, atol=1e-13)


def test_roddier_strehl_is_exp_minus_sigma2_for_a_fitting_error_psd():
    # fitting-error residual: von Karman PSD outside the circular cutoff 1/(2 d), at 2.2 um
    n, d_tel, pitch, r0, lam = 64, 8.0, 0.5, 0.12, 2.2e-6
    pupil = circular_pupil(n, d_tel)
    f = centred_coordinates(257, 1 / (2 * d_tel))  # up to the pupil Nyquist frequency
    fr = np.hypot(f[:, None], f[None, :])
    psd = _vk_psd(fr, r0, 25.0) * (fr > 1 / (2 * pitch)) * (0.5e-6 / lam) ** 2
    sigma2 = psd.sum() * (f[1] - f[0]) ** 2
    image = psf_from_psd(psd, f, pupil, d_tel)
    # the halo adds ~ sigma^2 (pitch / D)^2 on axis
    assert strehl_ratio(image) == pytest.approx(np.exp(-sigma2), rel=2e-3)
    assert strehl_ratio(image) >= np.exp(-sigma2)
    # batched over a leading axis (two r0)
    both = psf_from_psd(np.stack([psd, psd * 2 ** (5 / 3)]), f, pupil, d_tel)
    assert both[1].max() == pytest.approx(np.exp(-sigma2 * 2 ** (5 / 3)), rel=5e-3)


def test_roddier_psf_matches_monte_carlo_long_exposure():
    # periodic screens on a 2 D grid with the sampled PSD; their mean PSF is the Roddier PSF
    n, d, lam = 32, 4.0, 1.65e-6
    dx = d / n
    pupil = circular_pupil(n, d)
    f, _ = residual_psd_2d(np.zeros((n, n)), np.ones((n, n)), dx, padding=2)  # FFT axis, zero at n
    fr = np.hypot(f[:, None], f[None, :])
    psd = _vk_psd(fr, 0.15, 25.0) * (fr > 1 / (2 * d / 8)) * (0.5e-6 / lam) ** 2
    df = f[1] - f[0]
    model = psf_from_psd(psd, f, pupil, d, n_lambda_over_d=16)
    acc = LongExposurePSF(pupil, lam, d, n_lambda_over_d=16)
    rng = np.random.default_rng(3)
    for _ in range(100):
        phase = _screens_from_psd(rng, np.fft.ifftshift(psd), df, 8)[:, :n, :n]
        acc.add(phase * lam / (2 * np.pi))
    assert acc.n_frames == 1600
    assert acc.strehl() == pytest.approx(strehl_ratio(model), rel=3e-3)
    c = model.shape[0] // 2
    np.testing.assert_allclose(acc.mean()[c - 6 : c + 7, c - 6 : c + 7], model[c - 6 : c + 7, c - 6 : c + 7], atol=2e-3)
    assert acc.mean()[:, :4].mean() == pytest.approx(model[:, :4].mean(), rel=0.03)  # halo


def test_psd_integral_is_the_variance():
    rng = np.random.default_rng(8)
    n, dx = 64, 0.1
    screen = rng.standard_normal((n, n)) * 3e-8
    f, psd = residual_psd_2d(screen, np.ones((n, n)), dx)
    df = f[1] - f[0]
    assert f.size == 2 * n and f[n] == 0.0 and df == pytest.approx(1 / (2 * n * dx))
    assert psd.sum() * df**2 == pytest.approx(screen.var(), rel=1e-12)  # full aperture
    pupil = circular_pupil(n, n * dx, supersampling=1)
    _, psd_p = residual_psd_2d(screen, pupil, dx)
    assert psd_p.sum() * df**2 == pytest.approx(opd_rms(screen, pupil) ** 2, rel=1e-12)  # pupil


def test_radial_psd_of_von_karman_screens_follows_the_model():
    rng = np.random.default_rng(12)
    n, dx, r0, L0 = 128, 0.1, 0.2, 10.0
    f = np.fft.fftfreq(n, dx)
    model2d = _vk_psd(np.hypot(f[:, None], f[None, :]), r0, L0)
    model2d[0, 0] = 0.0
    screens = _screens_from_psd(rng, model2d, 1 / (n * dx), 20)  # (40, n, n) rad, periodic
    freq, radial = residual_psd(screens, np.ones((n, n)), dx, padding=1)
    mean = radial.mean(axis=0)
    band = (freq > 0.3) & (freq < 4.0)
    np.testing.assert_allclose(mean[band], _vk_psd(freq[band], r0, L0), rtol=0.15)
    # the ring average is a density per unit area of the frequency plane: int 2 pi f PSD df over an
    # annulus is the 2-D integral over it (rings 3 .. Nyquist, where rings are smooth enough)
    df = freq[1] - freq[0]
    f2, psd2 = residual_psd_2d(screens, np.ones((n, n)), dx, padding=1)
    ring = np.hypot(f2[:, None], f2[None, :])
    annulus = (ring >= 2.5 * df) & (ring < (freq.size - 0.5) * df)
    expected = psd2.mean(axis=0)[annulus].sum() * df**2
    integral = np.sum((mean * 2 * np.pi * freq * df)[3:])
    assert integral == pytest.approx(expected, rel=0.03)


@pytest.mark.parametrize("oversampling", [1, 2, 3])
def test_long_exposure_full_field_by_fft_equals_the_mft(oversampling):
    """Full field at an integer oversampling: the accumulator's zero-padded FFT gives the MFT's PSF
    (the same samples, u_j = (j - L/2)/s lambda/D; only the phase of the centring differs)."""
    n = 40
    pupil = circular_pupil(n, 4.0)
    opd = np.random.default_rng(7).standard_normal((3, n, n)) * 120e-9
    acc = LongExposurePSF(pupil, [1.2e-6, 2.2e-6], 4.0, oversampling=oversampling)
    assert acc._fft_bins is not None  # the FFT path is taken
    acc.add(opd)
    expected = psf(pupil, opd[:, None], np.array([1.2e-6, 2.2e-6]), oversampling=oversampling).mean(axis=0)
    np.testing.assert_allclose(acc.mean(), expected, rtol=0, atol=1e-13)
