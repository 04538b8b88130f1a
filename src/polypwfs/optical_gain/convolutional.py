"""Convolutional model of the modulated pyramid and optical gains from a PSF.

Model (Fauvarque et al. 2019, JOSA A 36, 1241, "Kernel formalism applied to Fourier-based wave
front sensing in presence of residual phases"; Chambouleyron et al. 2020, A&A 644, A6,
Sec. 2-3). To first order in a small phase ``phi`` the pyramid's detector-plane intensities
respond linearly, ``I(phi) = I_0 + IR * phi`` (``*`` a convolution in the pupil plane), with the
impulse response

    IR = 2 Im[ conj(m^) . FT(m omega) ],      omega = modulation ring (x) PSF,  sum(omega) = 1,

``m`` the pyramid mask and ``omega`` the distribution of light on the mask: the modulation ring
convolved with the PSF on the pyramid tip (the diffraction-limited PSF at calibration, the
AO-corrected long-exposure PSF on sky). In the Fourier domain of the phase (the focal
coordinate u, in lambda/D, is the spatial frequency of the phase in cycles per pupil) the
convolution is a product with the transfer function

    TF(u) = i [A(u) - conj(A(-u))],   A(u) = sum_a omega(a) S(a + u) conj(m(a)) m(a + u),

so that ``(IR * f)(x') = sum_u TF(u) FT[f](u) exp(2 pi i u x') du^2``, with ``S`` the square field
stop: light at a on the mask carries the phase frequency u to a + u, which must pass it (the
stop is upstream of the modulation mirror and moves with the PSF; taking it in the mask frame is
off by at most the modulation radius). The derivation replaces the reference field of modulation point
a on the detector by its infinite-pupil value ``m(a)``. A *bare* ring of Diracs (``omega``
without the PSF) overestimates the response of the end-to-end sensor by 25-46%
(``shared/reference/physics_checks.md``); the calibration model convolves the ring with the
diffraction-limited PSF.

Pupil-edge term. For a finite pupil P the plain model ``dI = IR * (P phi)`` answers the jump of
``P phi`` at the rim with log-divergent edge signals that the sensor does not have (it even
answers a piston). Writing the exact first-order term ``-2 Im[conj(psi0_k) psi1_k]`` as
``-2 Im[conj(psi0_k) (psi1_k - phi psi0_k)]`` before making the same approximation gives

    dI = IR * (P phi) - phi_img . (IR * P),                                      (edge term)

``phi_img`` the pupil-weighted mean phase of each detector pixel seen through each pupil image.
It is exact for a piston and for the unmodulated roof prism, and it raises the column
correlation with the end-to-end interaction matrix of tip and tilt from ~0.5 to > 0.9
(``docs/optical-gains.md``, "Validation").

Geometry. :class:`ConvolutionalPyramid` takes every geometric parameter from a
:class:`~polypwfs.wfs.pyramid.Pyramid`: the same mask ``m(u) = exp(i 2 pi c (|u_x| + |u_y|))``
(:func:`~polypwfs.wfs.pyramid.pyramid_phase`, ``c = geometry.image_offset``), the same modulation
radii and points per wavelength, the same angular field stop, the detector sampling and pupil
footprints. Signals are the engine's full-frame intensities (:class:`~polypwfs.wfs.pyramid.
PyramidSignal`, ``s = I / sum I - I0 / sum I0`` on the footprint pixels) linearised about the
engine's calibration reference frame ``I0`` (one flat-wavefront propagation, as a real sensor
records it): ``ds = (dI - r sum dI) / eta`` with ``r = I0 / sum I0`` on the footprint and
``eta`` the fraction of the light inside the field stop that lands on the footprint (0.89-0.97:
the pupil and pyramid edges diffract light out of it). Interaction matrices are in signal per
metre rms of each unit-rms mode, as :func:`~polypwfs.reconstruction.calibration.push_pull` gives
them. On sky ``eta`` is larger (the halo lands far from the pyramid edges): it is modelled as
``sum_a omega(a) eta(a)`` with ``eta(a) ~ eta_far - d_x(a_x) - d_y(a_y)`` for a point source at
mask position a (two scans per wavelength), scaled to the engine's calibration value
(:meth:`ConvolutionalPyramid.footprint_fractions`). The model's focal grid has
``n_f = M - 1`` samples (odd, the optical axis on a sample) at the engine's pitch ``du``: the grid
of :func:`polypwfs.optics.psf.psf` with ``**model.psf_sampling``, so PSFs from
:mod:`polypwfs.optics.psf` are inputs as they are.

Optical gain of mode i (Chambouleyron et al. 2020, Sec. 3; paper Eq. OG and Eq. dI)::

    g_i = <IM_sky,i, IM_cal,i> / ||IM_cal,i||^2                                  (:func:`optical_gain`)

It is linear in ``IM_sky`` and ``IM_sky`` is linear in ``TF_sky``, so ``g_i = Re sum_u TF_sky(u)
Q_i(u) / ||IM_cal,i||^2`` with a fixed ``Q_i`` per wavelength (the adjoint of the signal map
applied to the calibration column): :meth:`ConvolutionalPyramid.optical_gains` computes the
calibration matrices once, then the gains of any number of sky PSFs with one matrix product per
wavelength, no transform per mode and PSF, and exactly the gains of the model's signals.

Fitting-error PSF. :func:`fitting_error_psd` is the von Karman PSD outside the correction band of
a DM of pitch d (square ``|f_x|, |f_y| < 1/(2d)`` or circular ``|f| < 1/(2d)``); its long-exposure
PSF is Roddier's ``OTF = OTF_tel exp(-D_phi / 2)`` (:func:`polypwfs.optics.psf.psf_from_psd`).
:class:`FittingErrorPSF` computes the same PSF for many (r0, wavelength) at once: the residual
phase covariance scales as ``r0^(-5/3) lambda^(-2)``, so it is computed once and rescaled.

Units: wavelengths, r0 (at 500 nm), L0, pitch and diameters in metres; phases in radians at the
stated wavelength; focal coordinates in lambda/D; PSFs in Strehl units or normalised to unit sum.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
import scipy.fft as sfft

from ..atmosphere.turbulence import REFERENCE_WAVELENGTH, fitting_error_variance, von_karman_psd
from ..optics.fourier import centred_coordinates
from ..optics.psf import focal_samples, psf as diffraction_psf, psf_from_otf, pupil_otf
from ..wfs.pyramid import Pyramid, PyramidGeometry, pyramid_phase

__all__ = [
    "Cutoff",
    "fitting_error_psd",
    "FittingErrorPSF",
    "ConvolutionalPyramid",
    "GainFunctionals",
    "optical_gain",
]

Cutoff = Literal["square", "circular"]


class GainFunctionals(NamedTuple):
    """The calibration side of :meth:`ConvolutionalPyramid.optical_gains` (its ``Q_i`` and norms).

    ``g_i(sky) = Re sum_u TF_sky(u) Q_i(u) / ||s_cal,i||^2 x eta_cal / eta_sky`` on the half focal
    plane ``u_x >= 0``; everything here depends on the calibration PSF and the modes only.
    """

    q_real: np.ndarray
    """Re Q, shape (n_wavelength, n_mode, n_f (half + 1)), C-contiguous."""
    q_imag: np.ndarray
    """Im Q, same shape."""
    norm: np.ndarray
    """``||s_cal,i||^2`` per wavelength and mode, shape (n_wavelength, n_mode) [per rad^2]."""
    eta_cal: np.ndarray
    """Footprint fraction of the calibration PSF per wavelength, shape (n_wavelength,)."""

_CIRCLE_SUBSAMPLES = 16
"""Sub-samples per axis of the frequency cells cut by a circular correction band."""


# ----------------------------------------------------------------------------------- gains
def optical_gain(im_sky: np.ndarray, im_cal: np.ndarray) -> np.ndarray:
    """Modal optical gains ``g_i = <IM_sky,i, IM_cal,i> / ||IM_cal,i||^2``.

    Chambouleyron et al. (2020), Sec. 3 (the diagonal of ``IM_cal^+ IM_sky`` within a few %
    for a nearly orthogonal IM); the paper's Eq. (OG) and Eq. (dI) use ``g`` as the loss of
    sensitivity of each mode between calibration and operation.

    Parameters
    ----------
    im_sky, im_cal : ndarray, shape (..., n_signal, n_mode)
        Interaction matrices on sky and at calibration (any common unit, e.g. signal per metre);
        leading axes broadcast (bands, r0, ...).

    Returns
    -------
    ndarray, shape (..., n_mode)
        Optical gains (dimensionless).
    """
    im_sky = np.asarray(im_sky)
    im_cal = np.asarray(im_cal)
    return np.sum(im_sky * im_cal, axis=-2) / np.sum(im_cal * im_cal, axis=-2)


# ---------------------------------------------------------------------- fitting error PSD
def _band_fraction(frequencies: np.ndarray, cutoff_frequency: float, cutoff: Cutoff) -> np.ndarray:
    """Fraction of each frequency cell outside the correction band, shape (n_f, n_f).

    Cells are ``df x df`` squares centred on the grid points (axis -1 is fx). Exact for the
    square band; for the circular band the cells that the circle crosses are sub-sampled.
    """
    f = np.asarray(frequencies, dtype=float)
    df = abs(f[1] - f[0])
    fc = cutoff_frequency
    if cutoff == "square":
        inside_1d = np.clip(np.minimum(f + df / 2, fc) - np.maximum(f - df / 2, -fc), 0.0, None) / df
        return 1.0 - inside_1d[:, None] * inside_1d[None, :]
    r = np.hypot(f[:, None], f[None, :])
    outside = (r > fc).astype(float)
    edge = np.abs(r - fc) <= df / np.sqrt(2.0)
    if np.any(edge):
        iy, ix = np.nonzero(edge)
        sub = centred_coordinates(_CIRCLE_SUBSAMPLES, df / _CIRCLE_SUBSAMPLES)  # (s,)
        fy = f[iy][:, None, None] + sub[None, :, None]
        fx = f[ix][:, None, None] + sub[None, None, :]
        outside[iy, ix] = np.mean(np.hypot(fx, fy) > fc, axis=(1, 2))
    return outside


def fitting_error_psd(
    frequencies: np.ndarray,
    r0: float,
    L0: float,
    pitch: float,
    wavelength: float = REFERENCE_WAVELENGTH,
    cutoff: Cutoff = "square",
) -> np.ndarray:
    """Phase PSD of the fitting error of a DM of pitch ``d`` on a square frequency grid.

    ``W_fit(f) = (500 nm / lambda)^2 W_vK(f; r0, L0)`` outside the correction band, 0 inside:
    square band ``|f_x|, |f_y| < 1/(2d)`` (a square actuator grid) or circular ``|f| < 1/(2d)``.
    Each grid value is W at the cell centre times the fraction of its ``df x df`` cell outside
    the band, so that ``sum(W) df^2`` converges to the fitting variance ``k (d/r0)^(5/3)``
    (k = 0.2313 square, 0.2740 circular, Kolmogorov) without the band-edge bias of point sampling.

    Parameters
    ----------
    frequencies : ndarray, shape (n_f,)
        Uniform frequency axis [cycles/m], as :func:`polypwfs.optics.psf.psf_from_psd` takes it
        (centred or FFT order); the grid is ``frequencies x frequencies``, axis -1 is fx.
    r0 : float
        Fried parameter at 500 nm [m].
    L0 : float
        Outer scale [m]; ``np.inf`` for Kolmogorov.
    pitch : float
        DM actuator pitch d [m]; the band edge is at ``1 / (2 d)``.
    wavelength : float
        Wavelength of the phase [m].
    cutoff : {"square", "circular"}
        Shape of the correction band.

    Returns
    -------
    ndarray, shape (n_f, n_f)
        W [rad^2 m^2 at ``wavelength``].
    """
    if cutoff not in ("square", "circular"):
        raise ValueError(f"cutoff: must be 'square' or 'circular', got {cutoff!r}")
    f = np.asarray(frequencies, dtype=float)
    outside = _band_fraction(f, 0.5 / pitch, cutoff)
    out = np.zeros_like(outside)
    keep = outside > 0
    fr = np.hypot(f[:, None], f[None, :])[keep]
    out[keep] = outside[keep] * von_karman_psd(fr, r0, L0) * (REFERENCE_WAVELENGTH / wavelength) ** 2
    return out


class FittingErrorPSF:
    """Long-exposure PSFs of the fitting error for any (r0, wavelength), computed once.

    Roddier (1981): ``OTF = OTF_tel exp(-D_phi / 2)``, ``D_phi = 2 (B(0) - B)``, ``B = FT^-1[W]``
    with ``W`` = :func:`fitting_error_psd`. Since W scales as ``r0^(-5/3) lambda^(-2)`` (at
    fixed L0), ``B`` is computed once, for r0 = 1 m at 500 nm, at the lags of the pupil grid
    (an FFT of the PSD on the pupil grid's frequency band ``|f_x|, |f_y| < 1/(2 dx)``, which
    holds every frequency those lags resolve) and rescaled. The residual beyond that band
    scatters light outside the focal field (beyond ``N/2`` lambda/D); it multiplies the PSF by
    ``exp(-sigma^2_beyond)`` (:func:`~polypwfs.atmosphere.turbulence.fitting_error_variance`
    with and without ``pixel_scale``), so the Strehl ratio is ``exp(-sigma^2)`` with the total
    fitting variance. ``include_beyond_grid=False`` drops that factor, and then the PSF equals
    :func:`polypwfs.optics.psf.psf_from_psd` of :func:`fitting_error_psd` on the same grid.

    Parameters
    ----------
    pupil : ndarray, shape (N, N)
        Pupil amplitude transmission.
    diameter : float
        Width of the pupil grid D [m] (pixel ``dx = D / N``).
    pitch : float
        Correction band edge ``1 / (2 pitch)`` [m] (the DM pitch d).
    L0 : float
        Outer scale [m].
    cutoff : {"square", "circular"}
        Shape of the correction band.
    include_beyond_grid : bool
        Include the variance beyond the grid's frequency band (see above).
    """

    def __init__(
        self,
        pupil: np.ndarray,
        diameter: float,
        pitch: float,
        L0: float,
        cutoff: Cutoff = "square",
        *,
        include_beyond_grid: bool = True,
    ) -> None:
        self.pupil = np.asarray(pupil, dtype=float)
        n = self.pupil.shape[-1]
        self.diameter = float(diameter)
        self.pitch = float(pitch)
        self.L0 = float(L0)
        self.cutoff = cutoff
        dx = self.diameter / n
        if not dx < self.pitch:
            raise ValueError(f"pitch: {pitch} m must exceed the pupil pixel {dx} m")
        size = sfft.next_fast_len(2 * n, real=False)
        size += size % 2
        self.frequencies = sfft.fftshift(sfft.fftfreq(size, dx))  # (size,), [cycles/m]
        df = self.frequencies[1] - self.frequencies[0]
        w1 = fitting_error_psd(self.frequencies, 1.0, self.L0, self.pitch, REFERENCE_WAVELENGTH, cutoff)
        cov = sfft.ifft2(sfft.ifftshift(w1)).real * (size * df) ** 2  # B at lags k dx, [rad^2]
        idx = np.arange(-(n - 1), n) % size
        cov = cov[np.ix_(idx, idx)]  # (2N-1, 2N-1)
        self._half_structure = cov - cov[n - 1, n - 1]  # B - B(0) = -D_phi / 2 for r0 = 1 m
        self._grid_variance = float(cov[n - 1, n - 1])
        beyond = 0.0
        if include_beyond_grid:
            total = fitting_error_variance(1.0, self.pitch, self.L0, cutoff)
            beyond = max(total - fitting_error_variance(1.0, self.pitch, self.L0, cutoff, pixel_scale=dx), 0.0)
        self._beyond_variance = beyond
        self._otf_tel = pupil_otf(self.pupil)
        self._otf_tel_sum = float(self._otf_tel.sum())

    @staticmethod
    def _scale(r0: float | np.ndarray, wavelength: float | np.ndarray) -> np.ndarray:
        """Factor from (r0 = 1 m, 500 nm) to (r0, wavelength): ``r0^(-5/3) (500 nm / lambda)^2``."""
        return np.asarray(r0, dtype=float) ** (-5.0 / 3.0) * (REFERENCE_WAVELENGTH / np.asarray(wavelength, dtype=float)) ** 2

    def grid_variance(self, r0: float | np.ndarray, wavelength: float | np.ndarray = REFERENCE_WAVELENGTH) -> np.ndarray:
        """Fitting variance held by the pupil grid's frequency band, ``sum W df^2`` [rad^2 at lambda]."""
        return self._grid_variance * self._scale(r0, wavelength)

    def variance(self, r0: float | np.ndarray, wavelength: float | np.ndarray = REFERENCE_WAVELENGTH) -> np.ndarray:
        """Total fitting variance sigma^2 of the PSF [rad^2 at lambda]; ``r0`` at 500 nm [m]."""
        return (self._grid_variance + self._beyond_variance) * self._scale(r0, wavelength)

    def otf(self, r0: float, wavelength: float) -> np.ndarray:
        """Long-exposure OTF at the pupil lags, shape (2N-1, 2N-1), unnormalised (``OTF_tel`` scale)."""
        a = float(self._scale(r0, wavelength))
        return self._otf_tel * np.exp(a * self._half_structure - a * self._beyond_variance)

    def psf(
        self,
        r0: float | np.ndarray,
        wavelength: float | np.ndarray,
        oversampling: float = 2,
        n_lambda_over_d: float | None = None,
    ) -> np.ndarray:
        """Long-exposure fitting-error PSFs in Strehl units on the focal grid of :func:`~polypwfs.optics.psf.psf`.

        Parameters
        ----------
        r0 : float or ndarray
            Fried parameter at 500 nm [m].
        wavelength : float or ndarray
            Imaging wavelength [m]; broadcasts against ``r0``. The grid is in lambda/D at each
            wavelength.
        oversampling, n_lambda_over_d : float
            Focal samples per lambda/D and full field width [lambda/D], as in
            :func:`polypwfs.optics.psf.psf`.

        Returns
        -------
        ndarray, shape (broadcast(r0, wavelength).shape + (n_out, n_out))
            PSF divided by the diffraction-limited peak; the Strehl ratio (the peak) is
            ``exp(-variance(r0, wavelength))`` up to the halo term (Roddier).
        """
        r0_b, wl_b = np.broadcast_arrays(np.asarray(r0, dtype=float), np.asarray(wavelength, dtype=float))
        n = self.pupil.shape[-1]
        n_out = focal_samples(n, oversampling, n_lambda_over_d)
        out = np.empty(r0_b.shape + (n_out, n_out))
        flat = out.reshape(-1, n_out, n_out)
        for k, (r, wl) in enumerate(zip(r0_b.ravel(), wl_b.ravel())):
            flat[k] = psf_from_otf(self.otf(r, wl), self._otf_tel_sum, oversampling, n_lambda_over_d)
        return out


# --------------------------------------------------------------------- convolutional model
class ConvolutionalPyramid:
    """Convolutional (linear) model of a :class:`~polypwfs.wfs.pyramid.Pyramid`, every wavelength at once.

    See the module docstring for the equations. Wavelength is a batch axis; PSFs may carry more
    leading batch axes (e.g. r0).

    Parameters
    ----------
    pyramid : Pyramid
        The end-to-end sensor whose geometry is modelled: pupil, wavelengths, modulation radii
        and points, field stop, detector sampling, footprints and calibration reference frame are
        read from it (no reference to it is kept).

    Attributes
    ----------
    geometry : PyramidGeometry
    wavelengths : ndarray, shape (n_wavelength,)
        [m].
    modulation_radii : ndarray, shape (n_wavelength,)
        [lambda/D at each wavelength].
    modulation_counts : ndarray, shape (n_wavelength,)
        Modulation points per wavelength.
    focal_coordinates : ndarray, shape (n_f,)
        Centred focal samples ``j du``, ``j = -(n_f-1)/2 .. (n_f-1)/2`` [lambda/D].
    footprint : ndarray of bool, shape (ny, nx)
        Detector pixels of the signals (the pyramid's pupil footprints).
    footprint_fraction : ndarray, shape (n_wavelength,)
        ``eta``: fraction of the light inside the field stop that the calibration reference frame
        puts on the footprint.
    """

    def __init__(self, pyramid: Pyramid) -> None:
        g: PyramidGeometry = pyramid.geometry
        self.geometry = g
        self.pupil = np.asarray(pyramid.pupil, dtype=float)
        self.wavelengths = np.asarray(pyramid.wavelengths, dtype=float).copy()
        self.modulation_radii = np.asarray(pyramid.modulation_radii, dtype=float).copy()
        self.modulation_counts = np.asarray(pyramid.modulation_counts, dtype=int).copy()
        self.footprint = pyramid.pupil_footprint()
        n_wl = self.wavelengths.size
        m = g.n_focal
        du = g.focal_pitch
        self.n_focal = m - 1  # odd: the optical axis is a sample; |u| < (M-1)/2 du as the engine's grid
        n_f = self.n_focal
        half = (n_f - 1) // 2
        self._index = np.arange(-half, half + 1)  # (n_f,) integer focal index j
        u = self._index * du
        self.focal_coordinates = u

        # field stop of fixed angle (the engine's): half-width in lambda/D at each wavelength
        stop_half = pyramid.field_stop * pyramid.modulation_wavelength / self.wavelengths
        stop = (np.abs(u)[None, :] <= stop_half[:, None] + 1e-12).astype(float)  # (n_wl, n_f)
        self._stop2d = stop[:, :, None] * stop[:, None, :]  # (n_wl, n_f, n_f)

        # pyramid mask and field stop, separable: X[j_u, j_a] = s(a + u) conj(p(a)) p(a + u),
        # p(v) = exp(i 2 pi c |v|): light at a on the mask carries the phase frequency u to
        # a + u, which must pass the stop (taken in the mask frame: the stop moves with the
        # PSF, off by at most the modulation radius)
        c = g.image_offset
        lattice = np.arange(-(n_f - 1), n_f) * du  # u + a, (2 n_f - 1,)
        p = np.exp(1j * pyramid_phase(lattice, c))
        lattice_stop = np.abs(lattice)[None, :] <= stop_half[:, None] + 1e-12  # (n_wl, 2 n_f - 1)
        shift = self._index[:, None] + self._index[None, :] + (n_f - 1)  # index of u + a
        pair = np.conj(p[self._index + (n_f - 1)])[None, :] * p[shift]  # (n_f, n_f)
        self._mask_pair = pair[None] * lattice_stop[:, shift]  # (n_wl, n_f, n_f)

        # the engine's modulation points a_k = r (cos t, sin t), t = 2 pi k / n_k, as a transfer
        # function on the zero-padded FFT grid of the PSF (shift theorem) and, for the bare
        # ring, as V[j, k] = conj(p(a_k)) p(u_j + a_k) per axis
        pad = int(np.ceil(self.modulation_radii.max() / du)) + 4
        self._ring_size = sfft.next_fast_len(n_f + 2 * pad)
        nu = sfft.fftfreq(self._ring_size)  # cycles per sample
        self._ring_ft = np.empty((n_wl, self._ring_size, self._ring_size), complex)
        self._bare = []
        for i, (r, n_k) in enumerate(zip(self.modulation_radii, self.modulation_counts)):
            t = 2 * np.pi * np.arange(n_k) / n_k
            ax, ay = r * np.cos(t), r * np.sin(t)
            ex = np.exp(-2j * np.pi * np.outer(ax / du, nu))  # (n_k, L)
            ey = np.exp(-2j * np.pi * np.outer(ay / du, nu))
            self._ring_ft[i] = ey.T @ ex / n_k
            vx = np.exp(1j * (pyramid_phase(u[:, None] + ax, c) - pyramid_phase(ax, c)))  # (n_f, n_k)
            vy = np.exp(1j * (pyramid_phase(u[:, None] + ay, c) - pyramid_phase(ay, c)))
            vx = vx * (np.abs(u[:, None] + ax) <= stop_half[i] + 1e-12)
            vy = vy * (np.abs(u[:, None] + ay) <= stop_half[i] + 1e-12)
            self._bare.append((vx, vy))

        # pupil-plane transform: the engine's pruned zero-padded DFT of size n_res / du
        n_res = g.n_res
        self._n_fft = int(round(n_res / du))
        self._centring = np.exp(2j * np.pi * u * (n_res - 1) / (2 * n_res))  # centred pupil origin
        self._pupil_energy = float(np.sum(self.pupil**2))

        # detector samples at x'_n = (n + 1/2) / (M du) [D], the engine's sub-pixel centres:
        # exp(2 pi i j (n + 1/2) / M) = pre-phase exp(i pi j / M), then an M-point DFT
        pre = np.exp(1j * np.pi * self._index / m)
        self._prephase = pre[:, None] * pre[None, :]  # (n_f, n_f)
        self._embed = self._index % m  # (n_f,) bin of j in the M-point DFT

        # calibration reference frame of the engine: shape r on the footprint and eta
        i0 = np.asarray(pyramid.reference_intensities, dtype=float)  # (n_wl, ny, nx)
        on_fp = i0[:, self.footprint]  # (n_wl, n_signal)
        self._reference = on_fp / on_fp.sum(axis=-1, keepdims=True)
        self.footprint_fraction = on_fp.sum(axis=-1) / i0.sum(axis=(-2, -1))

        # the pupil's own spectrum, for the edge term IR * P
        self._pupil_spectrum = self.mode_spectra(np.ones((1, n_res, n_res)))[0]

        # footprint fraction of the light at mask position a, eta(a) ~ eta_far - d_x(a_x) - d_y(a_y)
        # (the pyramid edges diffract light out of the footprint); scans along each axis with the
        # other coordinate beyond the stop, where the mask is a pure tilt
        self._eta_far = np.empty(n_wl)
        self._eta_drop = np.empty((n_wl, 2, n_f))  # [lambda, (x, y), a]
        for k in range(n_wl):
            far = stop_half[k] + 1.0
            self._eta_far[k], self._eta_drop[k, 0] = self._footprint_scan(k, far, c, axis=-1)
            _, self._eta_drop[k, 1] = self._footprint_scan(k, far, c, axis=-2)
        self._eta_cal_model = self._model_footprint_fraction(self.modulation_weights(self.diffraction_psf()))

    # ------------------------------------------------------------------ grids
    @property
    def n_wavelengths(self) -> int:
        return self.wavelengths.size

    @property
    def n_signals(self) -> int:
        """Signal length per wavelength (footprint pixels)."""
        return int(self.footprint.sum())

    @property
    def psf_sampling(self) -> dict[str, float]:
        """Keywords of :func:`polypwfs.optics.psf.psf` (and friends) for PSFs on the model's grid."""
        du = self.geometry.focal_pitch
        return {"oversampling": 1.0 / du, "n_lambda_over_d": (self.n_focal - 1) * du}

    def diffraction_psf(self) -> np.ndarray:
        """Diffraction-limited PSF on the model grid, shape (n_f, n_f), Strehl units.

        In lambda/D it is the same at every wavelength (:func:`polypwfs.optics.psf.psf` of a flat
        wavefront).
        """
        flat = np.zeros(self.pupil.shape)
        return diffraction_psf(self.pupil, flat, float(self.wavelengths[0]), **self.psf_sampling)

    def _phase_in_images(self, modes: np.ndarray) -> np.ndarray:
        """Phase seen through the four pupil images on the detector sub-samples, (..., M, M).

        Per detector pixel, the transmission-weighted mean of the map over the pupil pixels it
        covers, on all its sub-samples (so a piston is exact on every footprint pixel); 0 on the
        pixels that no pupil light reaches.
        """
        g = self.geometry
        n, f, sps = g.n_pixels, g.n_res // g.n_pixels, g.samples_per_pixel
        weight = self.pupil.reshape(n, f, n, f).sum(axis=(1, 3))
        local = (np.asarray(modes) * self.pupil).reshape(np.shape(modes)[:-2] + (n, f, n, f)).sum(axis=(-3, -1))
        local = np.where(weight > 0, local / np.where(weight > 0, weight, 1.0), 0.0)
        frame = np.zeros(local.shape[:-2] + g.detector_shape)
        for row in g.pupil_slots:
            for col in g.pupil_slots:
                frame[..., row : row + n, col : col + n] = local
        return np.repeat(np.repeat(frame, sps, axis=-2), sps, axis=-1)

    def _footprint_scan(self, k: int, far: float, c: float, axis: int) -> tuple[float, np.ndarray]:
        """Footprint fraction of a point source on the mask, scanned along one axis.

        Returns ``eta_far`` (both coordinates beyond the stop) and the drop ``eta_far - eta(a)``
        for ``a`` on the focal grid along ``axis`` (-1: a_x, -2: a_y), the other coordinate far,
        where the mask is a pure tilt along it. The fixed axis is transformed once, the scanned
        one per position (a batch of 1-D inverse transforms).
        """
        g = self.geometry
        m = g.n_focal
        u = self.focal_coordinates
        positions = np.concatenate([u, [far]])  # (n_f + 1,)
        scan = np.exp(1j * pyramid_phase(u[None, :] + positions[:, None], c))  # (n_f + 1, n_f)
        tilt = np.exp(1j * pyramid_phase(u + far, c))
        field = self._pupil_spectrum * self._stop2d[k]  # the diffraction field, cut by the stop
        pre = np.exp(1j * np.pi * self._index / m)
        if axis == -2:
            field = field.T  # scan along the last axis, then swap back
        # fixed axis (rows): tilt, pre-phase and the inverse DFT, (M, n_f)
        rows = np.zeros((m, self.n_focal), complex)
        rows[self._embed] = field * (tilt * pre)[:, None]
        rows = sfft.ifft(rows, axis=0, workers=-1)
        fp = self.footprint if axis == -1 else self.footprint.T
        eta = np.empty(positions.size)
        total = None
        for start in range(0, positions.size, 32):
            chunk = scan[start : start + 32] * pre  # (b, n_f)
            cols = np.zeros((chunk.shape[0], m, m), complex)
            cols[:, :, self._embed] = rows[None] * chunk[:, None, :]
            amp = sfft.ifft(cols, axis=-1, workers=-1)
            frames = self._bin(amp.real**2 + amp.imag**2)  # (b, ny, nx)
            if total is None:
                total = frames[0].sum()  # the same for every position (Parseval)
            eta[start : start + 32] = frames[:, fp].sum(axis=-1) / total
        return float(eta[-1]), eta[-1] - eta[:-1]

    def _model_footprint_fraction(self, omega: np.ndarray) -> np.ndarray:
        """``sum_a omega(a) eta(a)`` with the additive eta of the scans, shape (..., n_wl)."""
        drop_x = np.einsum("...ij,...j->...", omega, self._eta_drop[:, 0])
        drop_y = np.einsum("...ij,...i->...", omega, self._eta_drop[:, 1])
        return self._eta_far - drop_x - drop_y

    def footprint_fractions(self, psf: np.ndarray) -> np.ndarray:
        """Fraction ``eta`` of the light inside the field stop that reaches the footprint.

        The engine's calibration value times ``eta_model(omega) / eta_model(omega_cal)``, with
        ``eta_model = sum_a omega(a) eta(a)`` and ``eta(a)`` for a point at mask position a
        approximated as ``eta_far - d_x(a_x) - d_y(a_y)`` from two scans per wavelength (within
        0.5% of the engine for the diffraction-limited ring).

        Parameters
        ----------
        psf : ndarray, shape (..., n_wavelength, n_f, n_f) or (n_f, n_f)

        Returns
        -------
        ndarray, shape (..., n_wavelength)
        """
        return self._footprint_fraction_of(self.modulation_weights(psf))

    def _footprint_fraction_of(self, omega: np.ndarray) -> np.ndarray:
        return self.footprint_fraction * self._model_footprint_fraction(omega) / self._eta_cal_model

    # ------------------------------------------------------------------ model
    def _check_psf(self, psf: np.ndarray) -> np.ndarray:
        psf = np.asarray(psf, dtype=float)
        n_f = self.n_focal
        if psf.shape[-2:] != (n_f, n_f):
            raise ValueError(
                f"psf: expected (..., {n_f}, {n_f}) samples on the model grid "
                f"(psf(..., **model.psf_sampling)), got shape {psf.shape}"
            )
        if psf.ndim == 2:
            psf = np.broadcast_to(psf, (self.n_wavelengths, n_f, n_f))
        if psf.shape[-3] != self.n_wavelengths:
            raise ValueError(f"psf: axis -3 must be the {self.n_wavelengths} wavelengths, got shape {psf.shape}")
        return psf

    def modulation_weights(self, psf: np.ndarray) -> np.ndarray:
        """Light distribution on the mask, ``omega = ring (x) (S PSF)``, normalised to unit sum.

        The field stop ``S`` (upstream of the modulation mirror) cuts the PSF first; each of the
        engine's modulation points then shifts it (Fourier shift theorem on a zero-padded grid:
        the PSF is Nyquist sampled, so the interpolation is exact up to the truncation at the
        stop).

        Parameters
        ----------
        psf : ndarray, shape (..., n_wavelength, n_f, n_f) or (n_f, n_f)
            PSF on the model grid (any scale); a 2-D PSF serves every wavelength.

        Returns
        -------
        ndarray, shape (..., n_wavelength, n_f, n_f)
            omega (dimensionless, sum 1 over the grid).
        """
        psf = self._check_psf(psf) * self._stop2d
        n_f, size = self.n_focal, self._ring_size
        spec = sfft.fft2(psf, s=(size, size), workers=-1)
        spec *= self._ring_ft
        omega = sfft.ifft2(spec, workers=-1)[..., :n_f, :n_f].real
        return omega / omega.sum(axis=(-2, -1), keepdims=True)

    def transfer_functions(self, psf: np.ndarray | None) -> np.ndarray:
        """Transfer functions ``TF(u) = i [A(u) - conj(A(-u))]`` of the phase to the intensities.

        Parameters
        ----------
        psf : ndarray, shape (..., n_wavelength, n_f, n_f) or (n_f, n_f), or None
            PSF on the tip (calibration: :meth:`diffraction_psf`; on sky: a long-exposure PSF);
            ``None`` gives the bare ring of Diracs (overestimates the response, kept for
            comparison).

        Returns
        -------
        ndarray, shape (..., n_wavelength, n_f, n_f), complex
            TF on the focal grid (Hermitian: ``TF(-u) = conj(TF(u))``).
        """
        if psf is None:
            k = np.stack([vy @ vx.T / vx.shape[1] for vx, vy in self._bare])  # (n_wl, n_f, n_f)
            return 1j * (k - np.conj(k[..., ::-1, ::-1]))
        return self._transfer_from_omega(self.modulation_weights(psf))

    def _transfer_from_omega(self, omega: np.ndarray) -> np.ndarray:
        pair = self._mask_pair  # (n_wl, n_f, n_f)
        k = pair @ omega @ np.swapaxes(pair, -1, -2)  # K[u_y, u_x], complex
        return 1j * (k - np.conj(k[..., ::-1, ::-1]))

    def _response(self, psf: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Transfer functions and footprint fractions of a PSF (``None``: bare ring, eta of calibration)."""
        if psf is None:
            return self.transfer_functions(None), self.footprint_fraction
        omega = self.modulation_weights(psf)
        return self._transfer_from_omega(omega), self._footprint_fraction_of(omega)

    def mode_spectra(self, modes: np.ndarray, batch: int = 32) -> np.ndarray:
        """Fourier transforms ``E1 = sum_x P(x) phi(x) exp(-2 pi i u.x)`` of maps on the focal grid.

        The engine's pruned zero-padded DFT (x first on the real input, then y on the kept
        columns), with the phase of the centred pupil origin.

        Parameters
        ----------
        modes : ndarray, shape (n_mode, n_res, n_res)
            Maps (e.g. unit-rms KL modes, :meth:`~polypwfs.optics.modes.ModalBasis.maps`).
        batch : int
            Maps per FFT batch (memory ~ batch x n_res x n_f x 16 bytes).

        Returns
        -------
        ndarray, shape (n_mode, n_f, n_f), complex128
            E1 per unit of the maps, without the ``dx^2`` of a continuous transform (it cancels
            in the normalisation).
        """
        modes = np.asarray(modes)
        n_f, half, n_fft = self.n_focal, (self.n_focal - 1) // 2, self._n_fft
        rows = self._index % n_fft
        out = np.empty((modes.shape[0], n_f, n_f), complex)
        for start in range(0, modes.shape[0], batch):
            field = modes[start : start + batch] * self.pupil  # (b, N, N) real
            rx = sfft.rfft(field, n=n_fft, axis=-1, workers=-1)[..., : half + 1]  # bins 0..half
            full = np.concatenate([np.conj(rx[..., half:0:-1]), rx], axis=-1)  # bins -half..half
            out[start : start + batch] = sfft.fft(full, n=n_fft, axis=-2, workers=-1)[:, rows, :]
        out *= self._centring[:, None] * self._centring[None, :]
        return out

    def mode_frequencies(self, spectra: np.ndarray) -> np.ndarray:
        """Power-weighted mean spatial frequency of each mode, ``sum |u| |E1|^2 / sum |E1|^2``.

        Parameters
        ----------
        spectra : ndarray, shape (n_mode, n_f, n_f)
            :meth:`mode_spectra`.

        Returns
        -------
        ndarray, shape (n_mode,)
            [cycles per pupil]; compare with :attr:`modulation_radii` (lambda/D).
        """
        u = self.focal_coordinates
        power = spectra.real**2 + spectra.imag**2
        return np.einsum("mij,ij->m", power, np.hypot(u[:, None], u[None, :])) / power.sum(axis=(-2, -1))

    def _intensity_samples(self, products: np.ndarray) -> np.ndarray:
        """``dI`` on the detector sub-samples from ``TF E1`` products (..., n_f, n_f) -> (..., M, M).

        Fraction of the light inside the field stop per sample, per radian of phase. The
        products are Hermitian (``TF`` and ``E1`` are), so a real inverse FFT of the half plane
        ``u_x >= 0`` gives the same samples as the full complex one.
        """
        m = self.geometry.n_focal
        half = (self.n_focal - 1) // 2
        grid = np.zeros(products.shape[:-2] + (m, m // 2 + 1), complex)
        grid[..., self._embed[:, None], np.arange(half + 1)[None, :]] = (
            products[..., half:] * self._prephase[:, half:]
        )
        # irfft2's 1/M^2 cancels M^2 du^2 dx'^2 = 1; the pupil energy normalises the photons
        return sfft.irfft2(grid, s=(m, m), workers=-1) / self._pupil_energy

    def _forward_half(self, samples: np.ndarray) -> np.ndarray:
        """``h^_j = conj(pre_j) sum_n h_n exp(-2 pi i j n / M)`` of real sample maps on ``u_x >= 0``.

        (..., M, M) -> (..., n_f, half + 1): the adjoint of :meth:`_intensity_samples`'s
        transform, so that ``sum_x T(G)(x) h(x) = Re sum_u w(u) G(u) conj(h^(u)) / (M^2 sum P^2)``
        with ``w = 1`` on the column ``u_x = 0`` and 2 elsewhere.
        """
        half = (self.n_focal - 1) // 2
        spec = sfft.rfft2(samples, workers=-1)  # (..., M, M/2 + 1)
        return spec[..., self._embed, : half + 1] * np.conj(self._prephase[:, half:])

    def _bin(self, samples: np.ndarray) -> np.ndarray:
        """Sum the sps x sps sub-samples of each detector pixel, (..., M, M) -> (..., ny, nx)."""
        g = self.geometry
        ny, nx = g.detector_shape
        sps = g.samples_per_pixel
        return samples.reshape(samples.shape[:-2] + (ny, sps, nx, sps)).sum(axis=(-3, -1))

    def signals(
        self,
        tf: np.ndarray,
        modes: np.ndarray,
        spectra: np.ndarray | None = None,
        eta: np.ndarray | None = None,
        batch: int = 16,
    ) -> np.ndarray:
        """Linear full-frame signals of phase maps, in the normalisation of :class:`PyramidSignal`.

        ``dI = IR * (P phi) - phi_img (IR * P)`` on the engine's detector sub-samples, binned
        into pixels, cut to the footprint and linearised about the calibration reference,
        ``ds = (dI - r sum dI) / eta`` (module docstring).

        Parameters
        ----------
        tf : ndarray, shape (..., n_wavelength, n_f, n_f)
            :meth:`transfer_functions`.
        modes : ndarray, shape (n_mode, n_res, n_res)
            Phase maps [rad] (any unit: the signals are linear).
        spectra : ndarray, shape (n_mode, n_f, n_f), optional
            :meth:`mode_spectra` of ``modes`` (computed if not given).
        eta : ndarray, shape (..., n_wavelength), optional
            Footprint fractions (:meth:`footprint_fractions` of the PSF that made ``tf``);
            the calibration values by default.
        batch : int
            Maps per batch of inverse transforms.

        Returns
        -------
        ndarray, shape (..., n_wavelength, n_signal, n_mode)
            Signal per unit of each map.
        """
        eta = self.footprint_fraction if eta is None else eta
        return self._signals(np.asarray(tf), np.asarray(modes), spectra, np.arange(self.n_wavelengths), eta, batch)

    def _signals(
        self,
        tf: np.ndarray,
        modes: np.ndarray,
        spectra: np.ndarray | None,
        bands: np.ndarray,
        eta: np.ndarray,
        batch: int = 16,
        phase: np.ndarray | None = None,
    ) -> np.ndarray:
        """:meth:`signals` for the wavelengths ``bands`` (indices; ``tf`` axis -3 holds them).

        ``phase``: :meth:`_phase_in_images` of ``modes``, if already computed.
        """
        spectra = self.mode_spectra(modes) if spectra is None else spectra
        lead = tf.shape[:-2]  # (..., n_bands)
        pupil_response = self._intensity_samples(tf * self._pupil_spectrum)  # IR * P, (..., n_bands, M, M)
        ref = self._reference[bands][:, None, :]  # (n_bands, 1, n_signal)
        eta = np.asarray(eta)[..., None, None]  # (..., n_bands, 1, 1)
        out = np.empty(lead + (self.n_signals, modes.shape[0]))
        for start in range(0, modes.shape[0], batch):
            stop = min(start + batch, modes.shape[0])
            di = self._intensity_samples(tf[..., None, :, :] * spectra[start:stop])  # (..., n_bands, b, M, M)
            local = self._phase_in_images(modes[start:stop]) if phase is None else phase[start:stop]
            di -= local * pupil_response[..., None, :, :]
            fp = self._bin(di)[..., self.footprint]  # (..., n_bands, b, n_signal)
            fp = (fp - ref * fp.sum(axis=-1, keepdims=True)) / eta
            out[..., start:stop] = np.swapaxes(fp, -1, -2)
        return out

    def interaction_matrices(
        self, psf: np.ndarray | None, modes: np.ndarray, spectra: np.ndarray | None = None
    ) -> np.ndarray:
        """Model interaction matrices, in the units of :func:`~polypwfs.reconstruction.calibration.push_pull`.

        Parameters
        ----------
        psf : ndarray, shape (..., n_wavelength, n_f, n_f) or (n_f, n_f), or None
            PSF on the tip (see :meth:`transfer_functions`).
        modes : ndarray, shape (n_mode, n_res, n_res)
            Unit-rms OPD maps (dimensionless).
        spectra : ndarray, shape (n_mode, n_f, n_f), optional
            Precomputed :meth:`mode_spectra` of ``modes``.

        Returns
        -------
        ndarray, shape (..., n_wavelength, n_signal, n_mode)
            Signal per metre rms of each mode: ``signals * 2 pi / lambda``.
        """
        tf, eta = self._response(psf)
        s = self.signals(tf, modes, spectra, eta)
        return s * (2 * np.pi / self.wavelengths)[:, None, None]

    def optical_gains(
        self,
        psf_sky: np.ndarray,
        modes: np.ndarray,
        psf_cal: np.ndarray | None = None,
        *,
        spectra: np.ndarray | None = None,
        batch: int = 32,
        functionals: "GainFunctionals | None" = None,
    ) -> np.ndarray:
        """Optical gains ``g_i = <IM_sky,i, IM_cal,i> / ||IM_cal,i||^2`` of the model, for many PSFs.

        Exactly the gains of :meth:`interaction_matrices` (module docstring): per wavelength, the
        calibration columns ``c_i`` are mapped back through the adjoint of the signal map
        (footprint, binning, normalisation, edge term, inverse DFT) onto the focal grid,
        ``Q_i``, and ``<IM_sky,i, c_i> = Re sum_u TF_sky(u) Q_i(u)`` for every sky PSF at once.

        Parameters
        ----------
        psf_sky : ndarray, shape (..., n_wavelength, n_f, n_f) or (n_f, n_f)
            PSFs on sky (e.g. :meth:`FittingErrorPSF.psf` or long-exposure PSFs); leading axes
            are a batch (e.g. r0).
        modes : ndarray, shape (n_mode, n_res, n_res)
            Unit-rms modal maps.
        psf_cal : ndarray, optional
            Calibration PSF; :meth:`diffraction_psf` by default.
        spectra : ndarray, shape (n_mode, n_f, n_f), optional
            Precomputed :meth:`mode_spectra` of ``modes``.
        batch : int
            Modes per batch of transforms.
        functionals : GainFunctionals, optional
            :meth:`gain_functionals` of the same ``modes`` and ``psf_cal``, computed once and
            reused: they depend on the calibration only, so a loop that asks for the gains of a
            new long-exposure PSF at every update (:class:`~polypwfs.optical_gain.lut.PSFGains`)
            pays only for the sky PSF's transfer functions and one product per wavelength.
            ``modes``, ``psf_cal``, ``spectra`` and ``batch`` are then not used.

        Returns
        -------
        ndarray, shape (..., n_wavelength, n_mode)
        """
        if functionals is None:
            functionals = self.gain_functionals(modes, psf_cal, spectra=spectra, batch=batch)
        elif functionals.norm.shape[0] != self.n_wavelengths or (
                modes is not None and functionals.norm.shape[1] != np.shape(modes)[0]):
            raise ValueError(f"functionals: made for {functionals.norm.shape[0]} wavelengths x {functionals.norm.shape[1]} "
                             f"modes, this model has {self.n_wavelengths} wavelengths"
                             + (f" and {np.shape(modes)[0]} modes are given" if modes is not None else ""))
        tf_sky, eta_sky = self._response(psf_sky)  # (..., n_wl, n_f, n_f), (..., n_wl)
        lead = tf_sky.shape[:-3]
        n_wl, n_f, n_mode = self.n_wavelengths, self.n_focal, functionals.norm.shape[-1]
        half = (n_f - 1) // 2
        n_half = n_f * (half + 1)
        sky = np.moveaxis(tf_sky[..., half:].reshape((-1, n_wl, n_half)), 1, 0)  # (n_wl, n_cond, n_half)
        gains = np.empty((n_wl, sky.shape[1], n_mode))
        for k in range(n_wl):
            # Re(TF Q) = TF_r Q_r - TF_i Q_i, two real products over the half focal plane
            sky_r, sky_i = np.ascontiguousarray(sky[k].real), np.ascontiguousarray(sky[k].imag)
            num = sky_r @ functionals.q_real[k].T - sky_i @ functionals.q_imag[k].T
            gains[k] = num / functionals.norm[k]
        gains = np.moveaxis(gains, 0, 1).reshape(lead + (n_wl, n_mode))
        # Q was built with the calibration normalisation; on sky the signals divide by eta_sky
        return gains * (functionals.eta_cal / eta_sky)[..., None]

    def gain_functionals(
        self,
        modes: np.ndarray,
        psf_cal: np.ndarray | None = None,
        *,
        spectra: np.ndarray | None = None,
        batch: int = 32,
    ) -> "GainFunctionals":
        """The calibration side of :meth:`optical_gains`: ``Q_i`` and ``||s_cal,i||^2`` per wavelength.

        Parameters
        ----------
        modes : ndarray, shape (n_mode, n_res, n_res)
            Unit-rms modal maps.
        psf_cal : ndarray, optional
            Calibration PSF; :meth:`diffraction_psf` by default.
        spectra : ndarray, shape (n_mode, n_f, n_f), optional
            Precomputed :meth:`mode_spectra` of ``modes``.
        batch : int
            Modes per batch of transforms.

        Returns
        -------
        GainFunctionals
            ``2 n_wavelength n_mode n_f (n_f + 1) / 2`` floats (8 bytes each).
        """
        modes = np.asarray(modes)
        spectra = self.mode_spectra(modes) if spectra is None else spectra
        tf_cal, eta_cal = self._response(self.diffraction_psf() if psf_cal is None else psf_cal)
        n_wl, n_mode, half = self.n_wavelengths, modes.shape[0], (self.n_focal - 1) // 2
        q_real = np.empty((n_wl, n_mode, self.n_focal * (half + 1)))
        q_imag = np.empty_like(q_real)
        norm = np.empty((n_wl, n_mode))
        for k in range(n_wl):  # filled in place: the peak is the result plus one wavelength's Q
            q, norm[k] = self._gain_functional(k, tf_cal[k], float(eta_cal[k]), modes, spectra, batch)
            q_real[k], q_imag[k] = q.real, q.imag
        return GainFunctionals(q_real, q_imag, norm, np.asarray(eta_cal, float))

    def gain_functionals_bytes(self, n_mode: int) -> int:
        """Memory of :meth:`gain_functionals` for ``n_mode`` modes [bytes]."""
        half = (self.n_focal - 1) // 2
        return 8 * self.n_wavelengths * n_mode * (2 * self.n_focal * (half + 1) + 1)

    def _gain_functional(
        self, k: int, tf_cal: np.ndarray, eta: float, modes: np.ndarray, spectra: np.ndarray, batch: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``Q_i`` on the half plane ``u_x >= 0`` (n_mode, n_f (half + 1)) and ``||s_cal,i||^2``.

        ``<s(TF), c_i> = Re sum_{u_x >= 0} TF(u) Q_i(u)`` for the signals of :meth:`signals` at
        wavelength index ``k`` (per radian), ``c_i`` the calibration signal of mode i; the
        column weights (1 at ``u_x = 0``, 2 elsewhere) are folded into ``Q``.
        """
        g = self.geometry
        sps = g.samples_per_pixel
        ny, nx = g.detector_shape
        n_mode, n_f, m = modes.shape[0], self.n_focal, g.n_focal
        half = (n_f - 1) // 2
        ref = self._reference[k]
        weight = np.full(half + 1, 2.0)
        weight[0] = 1.0
        post = weight / (m * m * self._pupil_energy)  # (half + 1,)
        q = np.empty((n_mode, n_f * (half + 1)), complex)
        norm = np.empty(n_mode)
        for start in range(0, n_mode, batch):
            stop = min(start + batch, n_mode)
            phase = self._phase_in_images(modes[start:stop])  # (b, M, M)
            c = self._signals(
                tf_cal[None], modes[start:stop], spectra[start:stop], np.array([k]), np.array([eta]), batch, phase
            )[0]  # (n_signal, b)
            norm[start:stop] = np.sum(c * c, axis=0)
            # adjoint of the normalisation, the footprint cut and the binning
            v = (c - ref @ c) / eta  # (n_signal, b)
            frame = np.zeros((stop - start, ny, nx))
            frame[:, self.footprint] = v.T
            h = np.repeat(np.repeat(frame, sps, axis=-2), sps, axis=-1)  # (b, M, M)
            h_hat = self._forward_half(h)
            g_hat = self._forward_half(h * phase)
            qi = spectra[start:stop, :, half:] * np.conj(h_hat) - self._pupil_spectrum[:, half:] * np.conj(g_hat)
            q[start:stop] = (qi * post).reshape(stop - start, -1)
        return q, norm
