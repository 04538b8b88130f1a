"""Point-spread functions, Strehl ratios and residual phase power spectra.

PSF. The focal field of a pupil field ``E = P exp(2 pi i OPD / lambda)`` is its 2-D Fourier
transform, evaluated by the matrix Fourier transform (:mod:`polypwfs.optics.fourier`) on a
centred focal grid of ``n_out`` samples spaced ``1 / oversampling`` lambda/D, where D is the
width of the pupil grid. ``n_out`` is odd so that the optical axis is a sample (index
``n_out // 2``). PSFs are returned in *Strehl units*: divided by the peak ``|sum P|^2`` of the
diffraction-limited PSF of the same pupil, so a perfect wavefront has a value of exactly 1 on
axis and the Strehl ratio is the peak of the PSF (:func:`strehl_ratio`). Over one period of the
focal field (the first ``N * oversampling`` samples of the default full field, ``N`` lambda/D)
Parseval gives ``sum(psf) / oversampling^2 = N^2 sum(P^2) / (sum P)^2``, i.e. D^2 / A for a
binary pupil of area A, whatever the aberration (energy conservation).

Long exposure. :class:`LongExposurePSF` accumulates ``|E_focal|^2`` frame by frame.
:func:`psf_from_psd` gives the long-exposure PSF of a stationary residual phase of power spectrum
W directly (Roddier 1981, Prog. Opt. 19, 281): ``OTF = OTF_tel exp(-D_phi / 2)`` with
``D_phi = 2 (B(0) - B)`` and ``B = FT^-1[W]``. Its coherent core has the Strehl ratio
``exp(-sigma^2)``, ``sigma^2 = B(0) = int W d^2f``; the halo adds ``~ sigma^2 (l_c / D)^2`` on axis
(``l_c`` the correlation length of the residual), negligible for a fitting-error residual.

Residual PSD. :func:`residual_psd_2d` is the periodogram of the piston-removed OPD times the
pupil, normalised by the pupil's energy so that ``sum(psd) df^2`` equals the (transmission^2
weighted) mean square of the residual over the pupil exactly; :func:`residual_psd` is its
radial average.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

from .fourier import centred_coordinates, mft2, mft_matrix

__all__ = [
    "focal_samples",
    "psf",
    "strehl_ratio",
    "marechal_strehl",
    "opd_rms",
    "LongExposurePSF",
    "residual_psd_2d",
    "residual_psd",
    "radial_average",
    "psf_from_psd",
    "psf_from_otf",
    "pupil_otf",
]


def focal_samples(resolution: int, oversampling: float = 2, n_lambda_over_d: float | None = None) -> int:
    """Odd number of focal samples covering ``n_lambda_over_d`` lambda/D at ``oversampling``.

    ``n_lambda_over_d=None`` takes the full field of the pupil sampling, ``resolution`` lambda/D
    (the period of the discrete Fourier transform of the pupil grid).
    """
    width = resolution if n_lambda_over_d is None else n_lambda_over_d
    return 2 * int(round(width * oversampling / 2.0)) + 1


def _focal_matrix(n_in: int, pitch_in: float, n_out: int, oversampling: float, dtype: type) -> np.ndarray:
    """MFT matrix from pupil coordinates [D] to focal coordinates [lambda/D], (n_out, n_in)."""
    return mft_matrix(n_in, pitch_in, n_out, 1.0 / oversampling, dtype=dtype)


def _complex_dtype(opd: np.ndarray) -> type:
    return np.complex64 if np.asarray(opd).dtype == np.float32 else np.complex128


def psf(
    pupil: np.ndarray,
    opd: np.ndarray,
    wavelength: float | np.ndarray,
    oversampling: float = 2,
    n_lambda_over_d: float | None = None,
) -> np.ndarray:
    """Monochromatic PSF in Strehl units by matrix Fourier transform.

    Parameters
    ----------
    pupil : ndarray, shape (N, N)
        Pupil amplitude transmission.
    opd : ndarray, shape (..., N, N)
        Optical path difference [m]; leading axes are a batch (frames, wavelengths...). A float32
        OPD is propagated in single precision and gives a float32 PSF.
    wavelength : float or ndarray
        Wavelength [m]; an array must broadcast against ``opd.shape[:-2]``. The focal grid is in
        lambda/D at each wavelength.
    oversampling : float
        Focal samples per lambda/D (2 = Nyquist).
    n_lambda_over_d : float, optional
        Full width of the focal field [lambda/D]; the full field ``N`` by default.

    Returns
    -------
    ndarray, shape (broadcast(opd.shape[:-2], wavelength.shape) + (n_out, n_out))
        PSF divided by the diffraction-limited peak; sample ``[n_out // 2, n_out // 2]`` is on
        axis, ``n_out = focal_samples(N, oversampling, n_lambda_over_d)``.
    """
    pupil = np.asarray(pupil)
    n = pupil.shape[-1]
    n_out = focal_samples(n, oversampling, n_lambda_over_d)
    opd = np.asarray(opd)
    cdtype = _complex_dtype(opd)
    rdtype = np.float32 if cdtype == np.complex64 else np.float64
    a = _focal_matrix(n, 1.0 / n, n_out, oversampling, cdtype)  # (n_out, N)
    k = (2.0 * np.pi / np.asarray(wavelength, dtype=float))[..., None, None].astype(rdtype)
    field = (pupil.astype(rdtype) * np.exp(1j * k * opd)).astype(cdtype, copy=False)  # (..., N, N)
    focal = mft2(field, a, a)  # (..., n_out, n_out)
    return (focal.real**2 + focal.imag**2) / rdtype(np.sum(pupil) ** 2)


def strehl_ratio(psf_: np.ndarray) -> np.ndarray:
    """Strehl ratio of PSFs in Strehl units: the *peak* over the last two axes, shape (...).

    The peak (not the on-axis value) is used so that a residual tilt, which moves the image
    without degrading it, does not lower the Strehl ratio.
    """
    return np.max(psf_, axis=(-2, -1))


def marechal_strehl(opd_rms_: float | np.ndarray, wavelength: float | np.ndarray) -> float | np.ndarray:
    """Extended Marechal approximation S = exp(-(2 pi sigma / lambda)^2).

    ``opd_rms_`` is the piston-removed rms OPD sigma [m]; 250 nm at 2.2 um gives 0.601.
    """
    return np.exp(-((2.0 * np.pi * np.asarray(opd_rms_) / np.asarray(wavelength)) ** 2))


def opd_rms(opd: np.ndarray, pupil: np.ndarray) -> np.ndarray:
    """Piston-removed rms of ``opd`` (..., N, N) over the pupil, weighted by the transmission.

    ``sqrt(sum w (opd - <opd>)^2 / sum w)`` with ``<opd> = sum w opd / sum w``; shape (...), in the
    unit of ``opd``.
    """
    opd = np.asarray(opd)
    w = np.asarray(pupil, dtype=float)
    w_sum = w.sum()
    mean = np.sum(opd * w, axis=(-2, -1), keepdims=True) / w_sum
    return np.sqrt(np.sum(w * (opd - mean) ** 2, axis=(-2, -1)) / w_sum)


class LongExposurePSF:
    """Accumulator of the long-exposure PSF, ``mean over frames of |E_focal|^2``, in Strehl units.

    Parameters
    ----------
    pupil : ndarray, shape (N, N)
        Pupil amplitude transmission.
    wavelength : float or ndarray, shape (n_wavelength,)
        Imaging wavelength(s) [m].
    diameter : float
        Width of the pupil grid D [m]; sets the angular sampling :attr:`focal_pitch`.
    oversampling, n_lambda_over_d : float
        Focal sampling, as in :func:`psf`.

    Attributes
    ----------
    n_frames : int
        Frames accumulated so far.
    n_out : int
        Focal samples per axis.
    focal_pitch : float or ndarray
        Angular size of a focal sample, ``wavelength / (diameter * oversampling)`` [rad].
    """

    def __init__(
        self,
        pupil: np.ndarray,
        wavelength: float | np.ndarray,
        diameter: float,
        oversampling: float = 2,
        n_lambda_over_d: float | None = None,
    ) -> None:
        self.pupil = np.asarray(pupil, dtype=float)
        self.wavelength = np.asarray(wavelength, dtype=float)
        if self.wavelength.ndim > 1:
            raise ValueError(f"wavelength: expected a scalar or a 1-D array, got shape {self.wavelength.shape}")
        n = self.pupil.shape[-1]
        self.n_out = focal_samples(n, oversampling, n_lambda_over_d)
        self.focal_pitch = self.wavelength / (float(diameter) * oversampling)
        self._a = _focal_matrix(n, 1.0 / n, self.n_out, oversampling, np.complex128)  # (n_out, N)
        # The full field at an integer oversampling s is one period of the zero-padded FFT of
        # size L = s N (sample u_j = (j - L/2) / s lambda/D is FFT bin (j - L/2) mod L; the
        # centring of the MFT only changes the phase): |FFT|^2 then costs O(L^2 log L) instead
        # of the MFT's O(N L^2) (18 ms -> 3 ms per frame at 200 px, s = 2).
        size = n * oversampling
        self._fft_bins = None
        if n_lambda_over_d is None and float(size).is_integer() and int(size) + 1 == self.n_out:
            self._fft_size = int(size)
            self._fft_bins = (np.arange(self.n_out) - self._fft_size // 2) % self._fft_size
        self._k = (2.0 * np.pi / self.wavelength)[..., None, None]  # () or (n_wavelength,) + (1, 1)
        self._norm = np.sum(self.pupil) ** 2
        self._sum = np.zeros(self.wavelength.shape + (self.n_out, self.n_out))
        self.n_frames = 0

    def reset(self) -> None:
        """Forget the accumulated frames."""
        self._sum[...] = 0.0
        self.n_frames = 0

    def add(self, opd: np.ndarray) -> None:
        """Accumulate frames.

        Parameters
        ----------
        opd : ndarray, shape (..., N, N)
            Residual OPD [m]; every leading axis counts as frames.
        """
        opd = np.asarray(opd, dtype=float)
        frames = opd.reshape((-1,) + opd.shape[-2:])  # (n_frames, N, N)
        if self.wavelength.ndim:
            frames = frames[:, None]  # (n_frames, 1, N, N) against (n_wavelength, 1, 1)
        field = self.pupil * np.exp(1j * self._k * frames)  # (n_frames[, n_wavelength], N, N)
        if self._fft_bins is None:
            focal = mft2(field, self._a, self._a)
        else:
            spec = sfft.fft2(field, s=(self._fft_size, self._fft_size))  # (..., L, L)
            focal = spec[..., self._fft_bins, :][..., self._fft_bins]  # (..., n_out, n_out)
        self._sum += np.sum(focal.real**2 + focal.imag**2, axis=0) / self._norm
        self.n_frames += frames.shape[0]

    def mean(self) -> np.ndarray:
        """Mean PSF in Strehl units, shape (n_out, n_out) or (n_wavelength, n_out, n_out)."""
        if self.n_frames == 0:
            raise ValueError("LongExposurePSF: no frame accumulated yet")
        return self._sum / self.n_frames

    def strehl(self) -> float | np.ndarray:
        """Strehl ratio of the mean PSF (its peak), shape () or (n_wavelength,)."""
        return strehl_ratio(self.mean())

    def focal_coordinates(self) -> np.ndarray:
        """Angular coordinates of the focal samples [rad], shape (n_out,) or (n_wavelength, n_out)."""
        k = centred_coordinates(self.n_out)
        return np.asarray(self.focal_pitch)[..., None] * k


def residual_psd_2d(
    opd: np.ndarray, pupil: np.ndarray, pixel_scale: float, padding: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Two-dimensional power spectrum of the piston-removed OPD over the pupil.

    ``PSD(f) = |FFT[(opd - <opd>) w](f)|^2 dx^2 / sum(w^2)`` on an FFT grid of ``L = padding N``,
    so that ``sum(PSD) df^2 = sum w^2 (opd - <opd>)^2 / sum w^2`` exactly (Parseval), the
    residual variance for a binary pupil; ``<opd>`` is the w-weighted mean.

    Parameters
    ----------
    opd : ndarray, shape (..., N, N)
        Residual OPD [m].
    pupil : ndarray, shape (N, N)
        Pupil transmission w (``np.ones`` for a full-aperture screen).
    pixel_scale : float
        Pupil pixel dx [m].
    padding : int
        Zero padding factor of the FFT (frequency step ``df = 1 / (L dx)``).

    Returns
    -------
    frequencies : ndarray, shape (L,)
        Frequency axis [cycles/m], zero at index ``L // 2`` (``fftshift(fftfreq(L, dx))``), the
        same along both axes.
    psd : ndarray, shape (..., L, L)
        PSD [m^2 m^2, i.e. OPD^2 per (cycle/m)^2]; multiply by ``(2 pi / lambda)^2`` for
        rad^2 m^2 at lambda.
    """
    opd = np.asarray(opd)
    w = np.asarray(pupil, dtype=float)
    n = w.shape[-1]
    size = padding * n
    mean = np.sum(opd * w, axis=(-2, -1), keepdims=True) / w.sum()
    spec = sfft.fft2((opd - mean) * w, s=(size, size))  # (..., L, L)
    psd = sfft.fftshift(spec.real**2 + spec.imag**2, axes=(-2, -1)) * pixel_scale**2 / np.sum(w**2)
    frequencies = sfft.fftshift(sfft.fftfreq(size, pixel_scale))
    return frequencies, psd


def residual_psd(
    opd: np.ndarray, pupil: np.ndarray, pixel_scale: float, padding: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Radially averaged PSD of the piston-removed OPD over the pupil.

    Azimuthal mean of :func:`residual_psd_2d` in rings of width ``df = 1 / (padding N dx)``
    centred on ``k df``, ``k = 0 ... L // 2`` (up to the Nyquist frequency ``1 / (2 dx)``).
    ``sum_k psd_k n_k df^2`` (n_k pixels per ring) is the variance up to the Nyquist circle;
    ``int psd 2 pi f df`` approximates it.

    Returns
    -------
    frequencies : ndarray, shape (L // 2 + 1,)
        Ring centres [cycles/m].
    psd : ndarray, shape (..., L // 2 + 1)
        Radial PSD [m^2 m^2].
    """
    return radial_average(*residual_psd_2d(opd, pupil, pixel_scale, padding))


def radial_average(frequencies: np.ndarray, psd2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuthal mean of a 2-D PSD in rings of width ``df`` centred on ``k df`` (see :func:`residual_psd`).

    Linear in ``psd2``: the radial average of a mean of periodograms is the mean of their radial
    averages, so a long exposure can accumulate 2-D periodograms and average once.

    Parameters
    ----------
    frequencies : ndarray, shape (L,)
        Frequency axis of :func:`residual_psd_2d` [cycles/m].
    psd2 : ndarray, shape (..., L, L)

    Returns
    -------
    frequencies : ndarray, shape (L // 2 + 1,)
    psd : ndarray, shape (..., L // 2 + 1)
    """
    freq = frequencies
    size = freq.size
    df = freq[1] - freq[0]
    ring = np.rint(np.hypot(freq[:, None], freq[None, :]) / df).astype(np.int64).ravel()  # (L^2,)
    n_rings = size // 2 + 1
    inside = ring < n_rings
    counts = np.bincount(ring[inside], minlength=n_rings)  # (n_rings,)
    flat = psd2.reshape((-1, size * size))[:, inside]  # (n_batch, n_inside)
    sums = np.stack([np.bincount(ring[inside], weights=row, minlength=n_rings) for row in flat])
    radial = (sums / counts).reshape(psd2.shape[:-2] + (n_rings,))
    return np.arange(n_rings) * df, radial


def psf_from_psd(
    psd: np.ndarray,
    frequencies: np.ndarray,
    pupil: np.ndarray,
    diameter: float,
    oversampling: float = 2,
    n_lambda_over_d: float | None = None,
) -> np.ndarray:
    """Long-exposure PSF of a stationary residual phase with power spectrum W (Roddier).

    ``PSF = FT[OTF_tel exp(B - B(0))] / sum OTF_tel`` with ``B(r) = sum_f W(f) exp(2 pi i f.r) df^2``
    evaluated at the lags of the pupil grid and ``OTF_tel`` the pupil autocorrelation. For
    ``W = 0`` it equals :func:`psf` of a flat wavefront exactly; the on-axis value is
    ``exp(-sigma^2)`` (plus the small halo term of the module docstring), ``sigma^2 = B(0)``.

    Parameters
    ----------
    psd : ndarray, shape (..., n_f, n_f)
        Phase PSD W [rad^2 m^2 at the imaging wavelength] on the grid ``frequencies`` x
        ``frequencies`` (axis -1 is fx); leading axes are a batch (e.g. r0, wavelength).
    frequencies : ndarray, shape (n_f,)
        Uniformly spaced frequency axis [cycles/m] (centred, or as :func:`residual_psd_2d`
        returns it). The lag extent that the grid resolves, ``1 / df``, should exceed the
        correlation length of the residual (``1/df >= 2 D`` for any PSD).
    pupil : ndarray, shape (N, N)
        Pupil amplitude transmission.
    diameter : float
        Width of the pupil grid D [m] (pixel ``D / N``).
    oversampling, n_lambda_over_d : float
        Focal sampling, as in :func:`psf`.

    Returns
    -------
    ndarray, shape (..., n_out, n_out)
        PSF in Strehl units on the focal grid of :func:`psf`.
    """
    pupil = np.asarray(pupil, dtype=float)
    n = pupil.shape[-1]
    frequencies = np.asarray(frequencies, dtype=float)
    df = frequencies[1] - frequencies[0]
    otf_tel = pupil_otf(pupil)  # (2N-1, 2N-1)
    # phase covariance B at the same lags, from the PSD
    lags = centred_coordinates(2 * n - 1, diameter / n)  # (2N-1,)
    to_lags = np.exp(2j * np.pi * np.outer(lags, frequencies))  # (2N-1, n_f)
    cov = mft2(np.asarray(psd, dtype=float), to_lags, to_lags).real * df**2  # (..., 2N-1, 2N-1)
    centre = n - 1
    b0 = cov[..., centre : centre + 1, centre : centre + 1]
    return psf_from_otf(otf_tel * np.exp(cov - b0), float(otf_tel.sum()), oversampling, n_lambda_over_d)


def pupil_otf(pupil: np.ndarray) -> np.ndarray:
    """Telescope OTF: autocorrelation of the pupil at the integer lags -(N-1) .. N-1.

    Returns
    -------
    ndarray, shape (2N-1, 2N-1)
        Unnormalised (its value at zero lag is ``sum P^2``).
    """
    pupil = np.asarray(pupil, dtype=float)
    n = pupil.shape[-1]
    size = sfft.next_fast_len(2 * n - 1)
    spec = sfft.fft2(pupil, s=(size, size))
    auto = sfft.ifft2(spec.real**2 + spec.imag**2).real
    idx = np.arange(-(n - 1), n) % size
    return auto[np.ix_(idx, idx)]


def psf_from_otf(
    otf: np.ndarray, otf_tel_sum: float, oversampling: float = 2, n_lambda_over_d: float | None = None
) -> np.ndarray:
    """PSF in Strehl units from an OTF sampled at the pupil lags (real and even).

    Parameters
    ----------
    otf : ndarray, shape (..., 2N-1, 2N-1)
        OTF at the integer lags of an N-pixel pupil grid, on the scale of :func:`pupil_otf`.
    otf_tel_sum : float
        Sum of the telescope OTF (the diffraction-limited peak).
    oversampling, n_lambda_over_d : float
        Focal sampling, as in :func:`psf`.

    Returns
    -------
    ndarray, shape (..., n_out, n_out)
    """
    n = (otf.shape[-1] + 1) // 2
    n_out = focal_samples(n, oversampling, n_lambda_over_d)
    a = _focal_matrix(2 * n - 1, 1.0 / n, n_out, oversampling, np.complex128)  # (n_out, 2N-1)
    # a real, even OTF gives PSF = C OTF C^T - S OTF S^T (C, S the real and imaginary parts)
    c, s = a.real, a.imag
    return (c @ otf @ c.T - s @ otf @ s.T) / otf_tel_sum
