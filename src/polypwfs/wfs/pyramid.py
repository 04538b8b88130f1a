"""Modulated pyramid wavefront sensor with a wavelength axis.

One :class:`Pyramid` senses every wavelength at once. A single modulation mirror gives the same
*angular* modulation radius at every wavelength: ``r_mod(lambda) = r_ref lambda_ref / lambda`` in
units of lambda/D, so the number of modulation points adapts per wavelength. The paper
(Magniez et al., Sec. "Simulation framework") scales the modulation in the same way with one
OOPAO sensor per band; here the wavelengths are a batch axis of one sensor.

Optical model (Fraunhofer, per wavelength lambda and modulation point k)::

    E_lambda(u)    = S(u) * FT[ P(x) exp(i 2 pi OPD(x) / lambda) ](u)      (focal field, u in lambda/D)
    I_lambda(x)    = (1/n_k) sum_k | FT^-1[ E_lambda(u) m(u + a_k) ](x) |^2   (detector plane)
    m(u)           = exp(i 2 pi c (|u_x| + |u_y|))                         (4-sided pyramid, apex at u = 0)

``a_k`` are the modulation points on a circle of radius ``r_mod(lambda)`` and ``S`` a square field
stop in the focal plane upstream of the modulation mirror (it moves with the PSF). Moving the PSF
by ``a_k`` relative to the pyramid is done in two exact steps: the whole number of focal samples
nearest to ``a_k`` shifts the sampled mask, and the remainder tilts the pupil before a pruned
forward DFT, one per modulation point, onto a focal plane no larger than the field stop; each
point then costs one inverse FFT of that plane. (Shifting the mask by the sub-sample remainder
too would save the per-point forward DFT but biases the low-order response: docs/peers.md.)

Sampling. The detector has ``n_pixels`` pixels across each pupil image and the pupil-plane field is
computed at ``samples_per_pixel`` samples per detector pixel. The focal grid then spans
``n_pixels * samples_per_pixel`` lambda/D (the field stop: +-50 lambda/D at the reference wavelength
for the paper's 50 px and 2 samples per pixel) at a pitch of ``n_pixels * samples_per_pixel / M``
lambda/D with ``M = 2 (n_pixels + gap) samples_per_pixel``; the pupil images of the four faces land
at whole detector pixels with ``gap`` pixels between them. The angular field stop is the same at
every wavelength (it is narrower in lambda/D at long wavelengths).

Intensities are returned as the fraction of the photons entering the pyramid that land in each
detector pixel, shape ``(n_wavelength, ny, nx)``; their sum is the fraction of the focal-plane
energy inside the field stop (1 minus the light the stop rejects).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..optics.fourier import centred_coordinates, planned_fft, resolve_fft_backend
from ..optics.glass import prism_stack_deviation
from . import kernels as _kernels
from .kernels import resolve_kernel

__all__ = [
    "Pyramid",
    "PyramidGeometry",
    "PyramidSignal",
    "image_offsets",
    "modulation_point_count",
    "modulation_angles",
    "pyramid_mask_factors",
    "pyramid_optics",
    "pyramid_phase",
]

MASK_MEMORY_BUDGET = 256 * 2**20
"""Bytes above which the pyramid keeps separable mask factors instead of full 2-D masks."""


def modulation_point_count(radius: float) -> int:
    """Number of modulation points for a radius in lambda/D: ``4 ceil(2 pi r / 4)``.

    One point per lambda/D of circumference, rounded up to a multiple of four so that the four
    faces are sampled symmetrically (the rule OOPAO uses); 1 when ``radius == 0``.
    """
    if radius <= 0:
        return 1
    return int(4 * np.ceil(2 * np.pi * radius / 4 - 1e-9))


def pyramid_phase(u: np.ndarray, c: float | np.ndarray) -> np.ndarray:
    """One-dimensional factor of the pyramid phase, ``2 pi c |u|`` [rad].

    The 4-sided pyramid mask is separable, ``m(u_x, u_y) = exp(i 2 pi c |u_x|) exp(i 2 pi c |u_y|)``;
    ``c`` is the offset of the pupil images from the optical axis [pupil diameters] and ``u`` the
    focal coordinate [lambda/D].
    """
    return 2 * np.pi * c * np.abs(u)


def modulation_angles(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wavelength index and angle of every modulation point, on one flat axis.

    ``counts[l]`` points at wavelength ``l``, at angles ``theta_j = 2 pi j / n`` taken in the
    order ``j = 0, 1, n-1, 2, n-2, ..., n/2``: the two points of each pair ``(j, n - j)`` have the
    same x position, so they are adjacent and share their row transforms (:class:`Pyramid`).

    Returns
    -------
    lam_index : ndarray of int, shape (n_items,)
    theta : ndarray, shape (n_items,) [rad]
    """
    lam_index = np.repeat(np.arange(len(counts)), counts)
    theta = []
    for n in counts:
        j = np.arange(n)
        order = np.lexsort((j, np.minimum(j, n - j)))
        theta.append(2 * np.pi * j[order] / n)
    return lam_index, np.concatenate(theta)


def pyramid_mask_factors(
    u: np.ndarray, whole_shift: np.ndarray, offset: np.ndarray, common_phase: np.ndarray,
    weight: np.ndarray, stop: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Separable factors of the sampled, shifted pyramid masks of every modulation point.

    ``m_k(u_y, u_x) = my_k(u_y) mx_k(u_x)`` with ``mx_k(u) = w_k S_k(u) exp(i [2 pi c_k |u + a_k,x|
    + phi(u)])`` (:func:`pyramid_phase`; ``a_k`` the whole-sample part of the PSF position of
    point ``k``, ``S_k`` the field stop, ``phi`` the phase that centres the focal grid, ``w_k``
    the amplitude normalisation) and ``my_k`` the same along y without ``w_k``.

    Parameters
    ----------
    u : ndarray, shape (M,)
        Focal sample coordinates [lambda/D].
    whole_shift : ndarray, shape (2, n_items)
        (x, y) whole-sample shifts of the mask [lambda/D] (multiples of the focal pitch).
    offset : ndarray, shape (n_items,)
        Pupil-image offset ``c`` of each point's mask [pupil diameters].
    common_phase : ndarray, shape (M,)
        Phase added along both axes [rad].
    weight : ndarray, shape (n_items,)
        Amplitude of each point (normalisation and 1/sqrt(n_points)).
    stop : ndarray, shape (n_items, M)
        Field-stop transmission along each axis.

    Returns
    -------
    mask_x, mask_y : ndarray, complex, shape (n_items, M) each
    """
    phase_x = pyramid_phase(u[None, :] + whole_shift[0][:, None], offset[:, None]) + common_phase
    phase_y = pyramid_phase(u[None, :] + whole_shift[1][:, None], offset[:, None]) + common_phase
    return np.exp(1j * phase_x) * (weight[:, None] * stop), np.exp(1j * phase_y) * stop


def image_offsets(
    wavelengths: np.ndarray,
    geometry: "PyramidGeometry",
    *,
    glass: str | None = None,
    apex_angle: float = 0.0,
    second_glass: str | None = None,
    second_apex_angle: float = 0.0,
    reference_wavelength: float | None = None,
    pupil_shift: float = 0.0,
    flattening: float = 1.0,
) -> np.ndarray:
    """Pupil-image offset from the axis ``c(lambda)`` [pupil diameters], the pyramid's face slope.

    A face deviating the beam by ``delta`` moves its pupil image by ``f_cam delta`` on the
    detector, and its focal-plane phase is ``2 pi c |u|`` with ``c = F delta`` (``u`` in
    lambda/D, ``F`` the focal ratio on the pyramid): ``c`` does not depend on lambda except
    through the glass, so::

        c(lambda) = c_ref delta(lambda) / delta(lambda_g),
        c_ref     = flattening * (n_pixels + gap) / (2 n_pixels) + pupil_shift / n_pixels

    with ``delta`` the deviation of a face (:func:`polypwfs.optics.glass.prism_stack_deviation`:
    one glass of apex ``apex_angle``, or a double pyramid with a second glass of opposed apex
    ``second_apex_angle``) and ``lambda_g`` the wavelength at which the images sit at their
    nominal position (default: the middle of ``wavelengths``). No glass: ``c = c_ref``.

    Returns
    -------
    ndarray, shape (n_wavelength,)
    """
    wavelengths = np.atleast_1d(np.asarray(wavelengths, dtype=float))
    c_ref = flattening * geometry.image_offset + pupil_shift / geometry.n_pixels
    if glass is None:
        if second_glass is not None:
            raise ValueError("pyramid.second_glass: needs pyramid.glass")
        return np.full(wavelengths.size, c_ref)
    if not apex_angle > 0:
        raise ValueError(f"pyramid.apex_angle: must be > 0 [rad] with a glass, got {apex_angle}")
    lam_g = 0.5 * (wavelengths.min() + wavelengths.max()) if reference_wavelength is None else float(reference_wavelength)
    glasses, apexes = [glass], [apex_angle]
    if second_glass is not None:
        glasses.append(second_glass)
        apexes.append(-abs(second_apex_angle))
    d = prism_stack_deviation(glasses, apexes, np.append(wavelengths, lam_g))
    if abs(d[-1]) < 1e-12:
        raise ValueError("pyramid.second_apex_angle: the double pyramid does not deviate at the reference wavelength")
    return c_ref * d[:-1] / d[-1]


def pyramid_optics(cfg) -> dict:
    """Glass, registration and flattening arguments of :class:`Pyramid` from a
    :class:`~polypwfs.config.PyramidConfig` (its angles are in degrees)."""
    return {
        "glass": cfg.glass,
        "apex_angle": np.radians(cfg.apex_angle),
        "second_glass": cfg.second_glass,
        "second_apex_angle": np.radians(cfg.second_apex_angle),
        "glass_reference_wavelength": cfg.glass_reference_wavelength,
        "pupil_shift": cfg.pupil_shift,
        "flattening": cfg.flattening,
    }


@dataclass(frozen=True)
class PyramidGeometry:
    """Sampling of the pyramid focal plane and detector.

    Attributes
    ----------
    n_res : int
        Pupil-plane samples across the pupil diameter (input OPD grid).
    n_pixels : int
        Detector pixels across each pupil image.
    samples_per_pixel : int
        Pupil-plane field samples per detector pixel.
    gap : int
        Detector pixels between pupil images (even).
    """

    n_res: int
    n_pixels: int
    samples_per_pixel: int
    gap: int

    @property
    def n_focal(self) -> int:
        """Focal-plane (and detector-plane) samples per axis, ``M``."""
        return 2 * (self.n_pixels + self.gap) * self.samples_per_pixel

    @property
    def focal_pitch(self) -> float:
        """Focal-plane sample pitch [lambda/D]."""
        return self.n_pixels * self.samples_per_pixel / self.n_focal

    @property
    def focal_half_width(self) -> float:
        """Half-width of the focal grid [lambda/D]."""
        return 0.5 * self.n_pixels * self.samples_per_pixel

    @property
    def image_offset(self) -> float:
        """Distance of each pupil image centre from the axis [pupil diameters]."""
        return 0.5 * (self.n_pixels + self.gap) / self.n_pixels

    @property
    def detector_shape(self) -> tuple[int, int]:
        """Detector frame shape (ny, nx) [pixels]."""
        n = self.n_focal // self.samples_per_pixel
        return (n, n)

    @property
    def pupil_slots(self) -> tuple[int, int]:
        """First detector pixel (per axis) of the two pupil-image positions."""
        first = self.gap // 2
        return (first, first + self.n_pixels + self.gap)


class Pyramid:
    """Polychromatic modulated pyramid: one sensor, a wavelength axis.

    Parameters
    ----------
    pupil : ndarray, shape (n_res, n_res)
        Pupil amplitude transmission in [0, 1].
    wavelengths : array_like, shape (n_wavelength,)
        Wavelengths [m], sorted increasing.
    n_pixels : int
        Detector pixels across each pupil image; ``n_res`` must be a multiple of it.
    modulation : float
        Modulation radius [lambda/D] at ``modulation_wavelength``.
    modulation_wavelength : float, optional
        Reference wavelength of the modulation radius [m]; default the shortest wavelength.
    modulation_points : int, optional
        Modulation points at the reference wavelength; other wavelengths use
        ``modulation_point_count`` scaled by their radius. Default: automatic everywhere.
    samples_per_pixel : int
        Field samples per detector pixel (sets the field stop, see the module docstring).
    pupil_separation : int
        Gap between pupil images [detector pixels], even.
    field_stop : float, optional
        Half-width of the square field stop [lambda/D at the reference wavelength]; default and
        maximum: the focal grid half-width ``n_pixels * samples_per_pixel / 2``.
    precision : {"single", "double"}
        Floating-point precision of the propagation.
    n_threads : int, optional
        Threads for the batched inverse transforms (default: all cores, at most 8).
    fft_backend : str, optional
        FFT library (:data:`polypwfs.optics.fourier.FFT_BACKENDS`): ``"pyfftw"``, ``"ducc0"``,
        ``"mkl_fft"`` or ``"scipy"``; default (``None`` or ``"auto"``): the fastest installed
        (pyFFTW, then scipy.fft; docs/pyramid.md). Results agree to single-precision round-off.
    kernel : {"numpy", "numba"}, optional
        Implementation of the elementwise steps between the transforms (tilts, mask factors,
        the sum of ``|.|^2`` over the modulation points; :mod:`polypwfs.wfs.kernels`); default
        (``None`` or ``"auto"``): Numba when installed (the ``jit`` extra), else numpy. Results
        agree to round-off.
    glass, apex_angle, second_glass, second_apex_angle : optional
        Glass of the pyramid faces and their apex (base) angle [rad]; a second glass with an
        opposed apex makes a double pyramid. The pupil-image separation then follows the faces'
        deviation, ``c(lambda) = c_ref delta(lambda) / delta(lambda_g)`` (:func:`image_offsets`).
        ``glass=None``: an achromatic pyramid (the same separation at every wavelength).
    glass_reference_wavelength : float, optional
        Wavelength at which the pupil images sit at their nominal (registered) position [m];
        default the middle of the simulated range.
    pupil_shift : float
        Registration error: each pupil image is shifted outwards by this many detector pixels
        along both axes at the glass reference wavelength (0.5: half a pixel).
    flattening : float
        Face slope relative to the nominal pyramid, in (0, 1]; below
        ``n_pixels / (n_pixels + pupil_separation)`` the pupil images overlap (the flattened
        pyramid of Fauvarque et al. 2017).
    """

    def __init__(
        self,
        pupil: np.ndarray,
        wavelengths: np.ndarray,
        *,
        n_pixels: int,
        modulation: float,
        modulation_wavelength: float | None = None,
        modulation_points: int | None = None,
        samples_per_pixel: int = 2,
        pupil_separation: int = 4,
        field_stop: float | None = None,
        precision: str = "single",
        n_threads: int | None = None,
        fft_backend: str | None = None,
        kernel: str | None = None,
        glass: str | None = None,
        apex_angle: float = 0.0,
        second_glass: str | None = None,
        second_apex_angle: float = 0.0,
        glass_reference_wavelength: float | None = None,
        pupil_shift: float = 0.0,
        flattening: float = 1.0,
    ) -> None:
        pupil = np.asarray(pupil, dtype=float)
        wavelengths = np.atleast_1d(np.asarray(wavelengths, dtype=float))
        n_res = pupil.shape[-1]
        if pupil.ndim != 2 or pupil.shape[0] != n_res:
            raise ValueError(f"pupil: must be a square 2-D array, got shape {pupil.shape}")
        if n_res % n_pixels:
            raise ValueError(
                f"n_pixels: pupil sampling {n_res} must be a multiple of n_pixels ({n_pixels})"
            )
        if samples_per_pixel > n_res // n_pixels:
            raise ValueError(
                f"samples_per_pixel: {samples_per_pixel} exceeds the pupil samples per detector pixel "
                f"(resolution / n_pixels = {n_res // n_pixels}); the focal grid would be wider than the pupil DFT period"
            )
        if pupil_separation % 2:
            raise ValueError(f"pupil_separation: must be even, got {pupil_separation}")
        if np.any(np.diff(wavelengths) <= 0):
            raise ValueError("wavelengths: must be sorted increasing and distinct")
        if precision not in ("single", "double"):
            raise ValueError(f"precision: must be 'single' or 'double', got {precision!r}")
        if not (0.0 < flattening <= 1.0):
            raise ValueError(f"flattening: must be in (0, 1], got {flattening}")

        self.fft_backend = resolve_fft_backend(fft_backend)
        self.kernel = resolve_kernel(kernel)
        self.geometry = PyramidGeometry(n_res, n_pixels, samples_per_pixel, pupil_separation)
        self.pupil = pupil
        self.wavelengths = wavelengths
        self.precision = precision
        self._real = np.float32 if precision == "single" else np.float64
        self._complex = np.complex64 if precision == "single" else np.complex128
        self.modulation = float(modulation)
        self.modulation_wavelength = float(
            wavelengths[0] if modulation_wavelength is None else modulation_wavelength
        )
        g = self.geometry
        m = g.n_focal
        du = g.focal_pitch
        u = centred_coordinates(m, du)

        # --- modulation: fixed angle, radius in lambda/D scales as lambda_ref / lambda
        self.modulation_radii = self.modulation * self.modulation_wavelength / wavelengths
        if modulation_points is None:
            counts = [modulation_point_count(r) for r in self.modulation_radii]
        else:
            ref = max(modulation_point_count(self.modulation), 1)
            counts = [
                max(4 if r > 0 else 1, int(4 * np.ceil(modulation_points * modulation_point_count(r) / ref / 4)))
                if r > 0 else 1
                for r in self.modulation_radii
            ]
        self.modulation_counts = np.array(counts, dtype=int)

        # --- forward transform: zero-padded DFT of size n_fft = n_res / du (an integer since
        # n_res is a multiple of n_pixels), pruned: n_res rows first, then only the M focal
        # columns. A half-sample tilt puts the focal samples on the centred grid
        # u_k = (k - (M-1)/2) du; the phase of the pupil origin is folded into the masks.
        # A pupil tilt exp(2 pi i (M-1)/2 du x) shifts the spectrum so that DFT bins 0..M-1 are
        # the centred focal samples u_k = (k - (M-1)/2) du: the crop is a plain slice.
        self._n_fft = int(round(n_res / du))
        x = np.arange(n_res) / n_res  # [D], DFT origin at pixel 0
        tilt_y = np.exp(2j * np.pi * (m - 1) / 2 * du * x)  # (n_res,), applied along y after the rows
        self._field_weight = (pupil * tilt_y[None, :]).astype(self._complex)
        centring = 2 * np.pi * u * (n_res - 1) / (2 * n_res)  # E_centred = E_dft exp(2 pi i u x_c)

        # --- square field stop of fixed angle, upstream of the modulation mirror
        stop_ref = g.focal_half_width if field_stop is None else min(field_stop, g.focal_half_width)
        self.field_stop = float(stop_ref)
        stop_half = stop_ref * self.modulation_wavelength / wavelengths  # lambda/D at each lambda
        inside = (np.abs(u)[None, :] <= stop_half[:, None] + 1e-12).astype(float)  # (n_wl, M)

        # normalisation: I_n = |f_n|^2 dx'^2 / (sum|P|^2 dx^2) with E = dx^2 DFT,
        # f = du^2 ifft2(E m, norm="forward"), dx = 1/n_res, dx' = 1/(M du)
        # => amplitude scale du / (n_res M sqrt(sum|P|^2))
        scale = du / (n_res * m * np.sqrt(float(np.sum(pupil**2))))

        # --- pupil-image offset per wavelength (pyramid glass), registration, flattening
        self.image_offsets = image_offsets(
            wavelengths, g, glass=glass, apex_angle=apex_angle, second_glass=second_glass,
            second_apex_angle=second_apex_angle, reference_wavelength=glass_reference_wavelength,
            pupil_shift=pupil_shift, flattening=flattening,
        )  # (n_wl,) [pupil diameters]
        reach = (self.image_offsets.max() + 0.5) * n_pixels
        if reach > n_pixels + pupil_separation + 1e-9:
            raise ValueError(
                f"pupil_shift: the pupil images reach {reach:.2f} px from the axis, beyond the "
                f"detector half-width {n_pixels + pupil_separation} px (raise pupil_separation)"
            )
        # quadrants are cut where the images are, to the nearest whole pixel (re-registration).
        # The optical axis is at detector pixel 0 of the periodic frame: the images sit at
        # +-c n_pixels from it, i.e. at c n_pixels and (frame - c n_pixels).
        frame, c_med = 2 * (n_pixels + pupil_separation), float(np.median(self.image_offsets)) * n_pixels
        self.registered_slots = (int(np.round(c_med - n_pixels / 2)), int(np.round(frame - c_med - n_pixels / 2)))
        self._mask_grid = (u, du, x, tilt_y, centring, inside, scale)
        self.psf_offsets = np.zeros((wavelengths.size, 2))  # (n_wl, 2) [lambda/D at each lambda]
        self._build_masks()

        # --- work split: every thread gets a contiguous share of the flat (batch, row group)
        # list of about equal cost (one row pass per group, a column pass and an inverse per point)
        self._n_threads = max(1, min(8, os.cpu_count() or 1) if n_threads is None else n_threads)
        self._plans: dict[int, list] = {}
        self._pool = ThreadPoolExecutor(self._n_threads) if self._n_threads > 1 else None
        self._reference: np.ndarray | None = None
        self._workspaces: dict[int, dict] = {}
        self._kernels: dict[tuple[int, int], _PointTransforms] = {}

    def _build_masks(self) -> None:
        """Focal-plane masks and fractional pupil tilts of every (wavelength, modulation point).

        The PSF of wavelength ``lambda`` sits at ``a_k + o_lambda`` on the pyramid (``a_k`` the
        modulation points, ``o_lambda`` the static :attr:`psf_offsets`, e.g. residual atmospheric
        dispersion); the face slope of wavelength ``lambda`` is :attr:`image_offsets` ``[lambda]``.
        """
        g, wavelengths = self.geometry, self.wavelengths
        u, du, x, tilt_y, centring, inside, scale = self._mask_grid
        m = g.n_focal
        # Every (wavelength, modulation point) on one flat batch axis. The PSF position a_k
        # is split into a whole number of focal samples, applied by shifting the sampled mask
        # (exact on the grid), and a fraction, applied as a pupil tilt before the forward DFT
        # (exact for the band-limited field). Shifting the mask by the fraction instead would
        # resample its edges differently at every point and leave the diffraction that wraps
        # around the periodic detector plane coherent over the modulation cycle, biasing the
        # low-order response (by 15% for tip/tilt at the paper's sampling; docs/peers.md).
        half_sample = 0.5 / (g.n_pixels * g.samples_per_pixel)  # [D]
        lam_index, theta = modulation_angles(self.modulation_counts)
        c = self.image_offsets[lam_index]  # (n_items,) face slope [pupil diameters]
        radius = self.modulation_radii[lam_index]
        circle = np.stack([radius * np.cos(theta), radius * np.sin(theta)])  # (2, n_items) [lambda/D]
        shift = (circle + self.psf_offsets[lam_index].T) / du  # (2, n_items) samples
        # row groups: adjacent points of one wavelength at the same x share the row transforms
        # (cos theta_j = cos theta_{n-j} to round-off: made exactly equal)
        new_group = np.ones(lam_index.size, bool)
        new_group[1:] = (lam_index[1:] != lam_index[:-1]) | (np.abs(np.diff(shift[0])) > 1e-9)
        group = np.cumsum(new_group) - 1
        starts = np.flatnonzero(new_group)
        shift[0] = shift[0][starts][group]
        self._row_groups = np.stack([starts, np.append(starts[1:], lam_index.size)], axis=1)  # (n_group, 2)
        self._group_lam = lam_index
        whole = np.round(shift)
        frac = (shift - whole) * du  # (2, n_items) [lambda/D]
        self._tilt_x = np.exp(2j * np.pi * frac[0][:, None] * x[None, :]).astype(self._complex)  # (n_items, n_res)
        tilt_y_frac = np.exp(2j * np.pi * frac[1][:, None] * x[None, :]) * tilt_y[None, :]  # (n_items, n_res)
        self._tilt_y = tilt_y_frac.astype(self._complex)
        w = scale / np.sqrt(self.modulation_counts[lam_index])  # each point carries 1/n_k of the light
        mask_x, mask_y = pyramid_mask_factors(
            u, whole * du, c, centring + 2 * np.pi * u * half_sample, w, inside[lam_index]
        )
        # The mask is separable, m_k = my_k(u_y) mx_k(u_x), and mx_k is the same for every point
        # of a row group (one wavelength, one x position). As mx_k depends on u_x only, it
        # commutes with the column transforms (along y): it is applied with the y tilt before
        # them, as one table tilt_y_k(y) mx_k(u_x) per point (a plain product, no broadcast over
        # a stride-0 axis), and my_k (one row per point) after them. Above a memory budget the
        # table is not kept: mx is applied to the row group's transform, then the y tilt.
        n_items = lam_index.size
        self._mask_y = mask_y.astype(self._complex)  # (n_items, M) [point, u_y]
        if self.kernel == "numba":  # the compiled kernel forms the table's entries on the fly
            self._tilt_mask = None
            self._mask_x = mask_x.astype(self._complex)
        elif n_items * x.size * m * np.dtype(self._complex).itemsize <= MASK_MEMORY_BUDGET:
            # [point, y, u_x]
            self._tilt_mask = (tilt_y_frac[:, :, None] * mask_x[:, None, :]).astype(self._complex)
            self._mask_x = None
        else:
            self._tilt_mask = None
            self._mask_x = mask_x.astype(self._complex)
        self.modulation_angles = theta

    # ------------------------------------------------------------------ properties
    @property
    def n_wavelengths(self) -> int:
        return self.wavelengths.size

    @property
    def detector_shape(self) -> tuple[int, int]:
        """Detector frame shape (ny, nx) [pixels]."""
        return self.geometry.detector_shape

    @property
    def n_propagations(self) -> int:
        """Inverse transforms per frame (sum of modulation points over wavelengths)."""
        return int(self.modulation_counts.sum())

    @property
    def images_overlap(self) -> bool:
        """Whether neighbouring pupil images overlap at some wavelength (``2 c < 1``)."""
        return bool(np.any(2 * self.image_offsets < 1 - 1e-12))

    def set_psf_offsets(self, offsets: np.ndarray) -> None:
        """Move each wavelength's PSF on the pyramid by a static offset (a chromatic tip/tilt).

        Residual atmospheric dispersion tilts each wavelength by its own angle ``r(lambda)``;
        on the pyramid that is a shift of the PSF (and of its modulation circle) by
        ``r(lambda) D / lambda``. Applied exactly, in the masks and fractional pupil tilts, so
        frames cost the same as without. The cached :attr:`reference_intensities` are dropped
        (they follow the current offsets); sensors keep the references they calibrated with.

        Parameters
        ----------
        offsets : ndarray, shape (n_wavelength, 2)
            (x, y) offsets [lambda/D at each wavelength].
        """
        offsets = np.asarray(offsets, dtype=float)
        if offsets.shape != (self.n_wavelengths, 2):
            raise ValueError(f"psf_offsets: shape must be ({self.n_wavelengths}, 2), got {offsets.shape}")
        self.psf_offsets = offsets.copy()
        self._build_masks()
        self._plans = {}  # the row groups were rebuilt
        self._reference = None

    # ------------------------------------------------------------------ physics
    def _map(self, fn, n_items: int) -> None:
        """Run ``fn(thread_index, items)`` with items dealt round-robin to the threads."""
        if self._pool is None or n_items == 1:
            fn(0, range(n_items))
        else:
            list(self._pool.map(lambda t: fn(t, range(t, n_items, self._n_threads)), range(self._n_threads)))

    def pupil_fields(self, opd: np.ndarray) -> np.ndarray:
        """Pupil fields ``P exp(i 2 pi OPD / lambda)`` at every wavelength.

        Parameters
        ----------
        opd : ndarray, shape (n_batch, n_res, n_res)
            Optical path difference over the pupil grid [m].

        Returns
        -------
        ndarray, shape (n_batch, n_wavelength, n_res, n_res), complex
            Including the half-sample tilt that centres the focal grid (a workspace buffer).
        """
        opd = np.asarray(opd, dtype=self._real)
        n_batch, n_wl = opd.shape[0], self.n_wavelengths
        k = 2 * np.pi / self.wavelengths
        ws = self._workspace(n_batch)
        out = ws["fields"]

        def run(t: int, items: range) -> None:
            phase = ws["phase"][t]
            for item in items:
                b, lam = divmod(item, n_wl)
                field = out[b, lam]
                np.multiply(opd[b], self._real(k[lam]), out=phase)
                np.cos(phase, out=field.real)
                np.sin(phase, out=field.imag)
                field *= self._field_weight

        self._map(run, n_batch * n_wl)
        return out

    def _workspace(self, n_batch: int) -> dict:
        """Buffers reused from frame to frame (allocated once per batch size)."""
        ws = self._workspaces.get(n_batch)
        if ws is None:
            m, n_res, nt = self.geometry.n_focal, self.geometry.n_res, self._n_threads
            ws = {
                "fields": np.empty((n_batch, self.n_wavelengths, n_res, n_res), self._complex),
                "acc": np.empty((nt, n_batch, self.n_wavelengths, m, 2 * m), self._real),
                "out": np.empty((n_batch, self.n_wavelengths) + self.detector_shape, self._real),
                "phase": np.empty((nt, n_res, n_res), self._real),
            }
            if len(self._workspaces) > 4:
                self._workspaces.clear()
            self._workspaces[n_batch] = ws
        return ws

    def intensities(self, opd: np.ndarray, static_opd: np.ndarray | None = None) -> np.ndarray:
        """Detector-plane intensities at every wavelength for one or several OPDs.

        Parameters
        ----------
        opd : ndarray, shape (n_res, n_res) or (n_batch, n_res, n_res)
            Residual optical path difference [m], the same at every wavelength.
        static_opd : ndarray, shape (n_wavelength, n_res, n_res), optional
            A wavelength-dependent OPD of the sensor path added to ``opd`` at each wavelength
            [m] (chromatic non-common-path aberrations, :mod:`polypwfs.optics.ncpa`): the field
            at wavelength lambda is ``P exp(i 2 pi (OPD + static_opd[lambda]) / lambda)``.

        Returns
        -------
        ndarray, shape ([n_batch,] n_wavelength, ny, nx)
            Fraction of the photons entering the pyramid that land in each detector pixel.
        """
        opd = np.asarray(opd)
        single = opd.ndim == 2
        fields = self.pupil_fields(opd[None] if single else opd)
        if static_opd is not None:
            k = (2 * np.pi / self.wavelengths)[:, None, None]
            fields *= np.exp(1j * k * np.asarray(static_opd)).astype(self._complex)
        out = self._propagate(fields)
        return out[0] if single else out

    def _plan(self, n_batch: int) -> list[list[tuple[int, int, int, int, bool]]]:
        """Per-thread blocks ``(b, lam, start, stop, first)`` for ``n_batch`` OPDs.

        A block is one row group (points ``start:stop`` of the flat modulation axis, one
        wavelength, one x position); the threads get contiguous shares of about equal cost.

        ``first`` marks the first block a thread sees of a (batch, wavelength) pair: its
        |.|^2 is written, not added, so the accumulators need no zeroing.
        """
        plan = self._plans.get(n_batch)
        if plan is not None:
            return plan
        g, n_fft = self.geometry, self._n_fft
        m = g.n_focal
        row_cost = g.n_res * n_fft * np.log2(n_fft)  # FFT operation counts
        point_cost = m * n_fft * np.log2(n_fft) + 2 * m * m * np.log2(m)
        units = [(b, int(s), int(e)) for b in range(n_batch) for s, e in self._row_groups]
        cost = np.array([row_cost + (e - s) * point_cost for _, s, e in units])
        middle = np.cumsum(cost) - cost / 2
        owner = np.minimum((middle / cost.sum() * self._n_threads).astype(int), self._n_threads - 1)
        plan = []
        for t in range(self._n_threads):
            blocks, seen = [], set()
            for i in np.flatnonzero(owner == t):
                b, s, e = units[i]
                lam = int(self._group_lam[s])
                blocks.append((b, lam, s, e, (b, lam) not in seen))
                seen.add((b, lam))
            plan.append(blocks)
        self._plans[n_batch] = plan
        return plan

    def _kernel(self, thread: int, k: int) -> "_PointTransforms":
        """Buffers and planned transforms of one thread for blocks of ``k`` modulation points."""
        kern = self._kernels.get((thread, k))
        if kern is None:
            kern = _PointTransforms(k, self.geometry.n_res, self._n_fft, self.geometry.n_focal, self._complex, self.fft_backend)
            self._kernels[(thread, k)] = kern
        return kern

    def _propagate(self, fields: np.ndarray) -> np.ndarray:
        """Sum over modulation points of |ifft2(E m_k)|^2, binned into detector pixels.

        Returns the intensities, shape (n_batch, n_wavelength, ny, nx).
        """
        n_batch = fields.shape[0]
        ws = self._workspace(n_batch)
        plan = self._plan(n_batch)
        acc = ws["acc"]  # (n_threads, n_batch, n_wl, M_x, 2 M_y): |.|^2, transposed, re/im still interleaved
        kernels = [{k: self._kernel(t, k) for k in {e - s for _, _, s, e, _ in plan[t]}} for t in range(self._n_threads)]
        if self.kernel == "numba":
            inverse = self._inverse_compiled(fields, plan, acc, kernels)
        else:
            inverse = self._inverse_numpy(fields, plan, acc, kernels)
        if self._pool is None:
            inverse(0, None)
        else:
            list(self._pool.map(lambda t: inverse(t, None), range(self._n_threads)))
        return self._reduce(plan, acc, ws)

    def _inverse_compiled(self, fields, plan, acc, kernels):
        """The per-thread loop of :meth:`_propagate` with the compiled elementwise steps
        (:mod:`polypwfs.wfs.kernels`): the same operations as :meth:`_inverse_numpy`."""
        m, n_res = self.geometry.n_focal, self.geometry.n_res
        rows_times, outer_times, square_sum = _kernels.rows_times, _kernels.outer_times, _kernels.square_sum
        tilt_x, tilt_y, mask_x, mask_y = self._tilt_x, self._tilt_y, self._mask_x, self._mask_y

        def inverse(t: int, _items) -> None:
            mine = acc[t]
            for b, lam, s, e, first in plan[t]:
                kern = kernels[t][e - s]
                rows_times(fields[b, lam][None], tilt_x[s : s + 1], kern.rows_in[:, :, :n_res])
                kern.rows()
                outer_times(kern.rows_out[0, :, :m], tilt_y[s:e], mask_x[s:e], kern.cols_in[:, :n_res, :])
                kern.cols()
                rows_times(kern.cols_out_t[:, :, :m], mask_y[s:e], kern.focal)
                kern.inverse()
                square_sum(kern.focal.view(self._real), mine[b, lam], first)  # |.|^2 on (re, im)

        return inverse

    def _inverse_numpy(self, fields, plan, acc, kernels):
        """The per-thread loop of :meth:`_propagate` with numpy's elementwise operations."""
        m, n_res = self.geometry.n_focal, self.geometry.n_res

        def inverse(t: int, _items) -> None:
            mine = acc[t]
            for b, lam, s, e, first in plan[t]:
                kern = kernels[t][e - s]
                # forward: tilt by the fractional PSF shift, pruned zero-padded DFT (rows, then
                # the M focal columns); the zero padding of the inputs is never overwritten
                np.multiply(fields[b, lam], self._tilt_x[s], out=kern.rows_in[0, :, :n_res])
                kern.rows()  # shared by the points of the row group
                if self._tilt_mask is not None:
                    np.multiply(kern.rows_out[:, :, :m], self._tilt_mask[s:e], out=kern.cols_in[:, :n_res, :])
                else:
                    np.multiply(kern.rows_out[0, :, :m], self._mask_x[s], out=kern.rows_out[0, :, :m])
                    np.multiply(kern.rows_out[:, :, :m], self._tilt_y[s:e, :, None], out=kern.cols_in[:, :n_res, :])
                kern.cols()  # writes the focal plane transposed, [point, u_x, u_y]
                # the rest of the pyramid mask (shifted by whole samples) and of the field stop;
                # back to the detector
                np.multiply(kern.cols_out_t[:, :, :m], self._mask_y[s:e, None, :], out=kern.focal)
                kern.inverse()
                # |.|^2 in place on the interleaved (re, im) floats, summed over the points
                v = kern.focal.view(self._real)
                np.square(v, out=v)
                target = mine[b, lam]
                if first and len(v) > 1:
                    np.add(v[0], v[1], out=target)
                    rest = v[2:]
                elif first:
                    np.copyto(target, v[0])
                    rest = v[1:]
                else:
                    rest = v
                for plane in rest:
                    target += plane

        return inverse

    def _reduce(self, plan, acc, ws) -> np.ndarray:
        """Sum the threads' partial sums and bin them into detector pixels."""
        m = self.geometry.n_focal
        # sum the threads' partial sums and bin sps x sps samples into a pixel (along x a
        # pixel is 2 sps interleaved floats), one (batch, wavelength) pair per task
        owners: dict[tuple[int, int], list[int]] = {}
        for t, blocks in enumerate(plan):
            for b, lam, _, _, first in blocks:
                if first:
                    owners.setdefault((b, lam), []).append(t)
        pairs = list(owners.items())
        sps = self.geometry.samples_per_pixel
        ny, nx = self.detector_shape
        out = ws["out"]

        if self.kernel == "numba":
            def bin_sum(_t: int, items: range) -> None:
                for i in items:
                    (b, lam), threads = pairs[i]
                    _kernels.bin_sum(tuple(acc[t, b, lam] for t in threads), sps, out[b, lam])

            self._map(bin_sum, len(pairs))
            return out.copy()

        def reduce(t: int, items: range) -> None:
            for i in items:
                (b, lam), threads = pairs[i]
                total = acc[threads[0], b, lam]
                for other in threads[1:]:
                    total = total + acc[other, b, lam]
                # the planes are transposed, [x, y]: contiguous row pairs first, then the 2 sps
                # floats of a pixel (strided slices are far faster than a reduction over a
                # short trailing axis), written back as [y, x]
                rows = total.reshape(nx, sps, 2 * m)
                summed = rows[:, 0].copy()
                for j in range(1, sps):
                    summed += rows[:, j]
                cols = summed.reshape(nx, ny, 2 * sps)
                binned = cols[..., 0].copy()
                for j in range(1, 2 * sps):
                    binned += cols[..., j]
                np.copyto(out[b, lam], binned.T)

        self._map(reduce, len(pairs))
        return out.copy()

    # ------------------------------------------------------------------ references
    @property
    def reference_intensities(self) -> np.ndarray:
        """Intensities for a flat wavefront, shape (n_wavelength, ny, nx) (cached)."""
        if self._reference is None:
            self._reference = self.intensities(np.zeros(self.pupil.shape))
            self._reference.setflags(write=False)
        return self._reference

    def pupil_footprint(self, threshold: float = 0.0) -> np.ndarray:
        """Detector pixels covered by the four geometric pupil images, shape (ny, nx) bool.

        A pixel is in the footprint when the pupil transmission averaged over it exceeds
        ``threshold`` in any image at any wavelength: images at non-integer positions (glass
        dispersion, ``pupil_shift``) are resampled linearly, and overlapping images (flattened
        pyramid) are united.
        """
        g = self.geometry
        f = g.n_res // g.n_pixels
        binned = self.pupil.reshape(g.n_pixels, f, g.n_pixels, f).mean(axis=(1, 3))  # (n_px, n_px)
        ny, nx = self.detector_shape
        cover = np.zeros((ny, nx))
        # the optical axis is at pixel 0 of the periodic frame; images at +-c n_pixels from it
        for c in np.unique(np.round(self.image_offsets, 9)):
            for sy in (-1, 1):
                for sx in (-1, 1):
                    y0 = sy * c * g.n_pixels - 0.5 * g.n_pixels  # first pixel edge of the image
                    x0 = sx * c * g.n_pixels - 0.5 * g.n_pixels
                    cover = np.maximum(cover, _place(binned, y0, x0, (ny, nx)))
        return cover > threshold
    def quadrants(self, frame: np.ndarray) -> np.ndarray:
        """Cut the four pupil images out of detector frames.

        Parameters
        ----------
        frame : ndarray, shape (..., ny, nx)

        Returns
        -------
        ndarray, shape (..., 2, 2, n_pixels, n_pixels)
            ``[..., row, col, y, x]``: images in the lower/upper row and left/right column, cut
            at :attr:`registered_slots` (the geometric slots unless the images were moved by a
            whole pixel or more: glass, ``pupil_shift``).
        """
        g = self.geometry
        r0, r1 = self.registered_slots
        n = g.n_pixels
        rows = np.stack([frame[..., r0 : r0 + n, :], frame[..., r1 : r1 + n, :]], axis=-3)
        return np.stack([rows[..., r0 : r0 + n], rows[..., r1 : r1 + n]], axis=-3)

    def close(self) -> None:
        """Shut the worker threads down (also done when the object is collected)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order
        try:
            self.close()
        except Exception:
            pass

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_pool"] = None
        state["_workspaces"] = {}
        state["_kernels"] = {}  # FFT plans are bound to this process's buffers
        state["_plans"] = {}
        return state

    def __setstate__(self, state: dict) -> None:
        state.setdefault("kernel", "numpy")  # pickled before the compiled kernels existed
        self.__dict__.update(state)
        if self._n_threads > 1:
            self._pool = ThreadPoolExecutor(self._n_threads)


class _PointTransforms:
    """One thread's buffers and planned FFTs for a row group of ``k`` modulation points.

    The tilted pupil field, zero-padded to ``n_fft`` along x (``rows_in``, (1, n_res, n_fft)),
    and its row transforms (``rows_out``), shared by the ``k`` points; per point, the first
    ``M`` columns times the point's y tilt, zero-padded to ``n_fft`` along y (``cols_in``,
    (k, n_fft, M)), their column transforms written transposed (``cols_out_t``, (k, M, n_fft),
    ``[point, u_x, u_y]``: a strided write costs the FFT little, strided lines cost it 1.7x;
    sharing memory with ``rows_out``, consumed by then), and the masked focal plane (``focal``,
    (k, M, M), transposed too), transformed back to the detector in place. The padding is written once: out-of-place transforms leave their
    inputs unchanged.
    """

    def __init__(self, k: int, n_res: int, n_fft: int, m: int, dtype: type, backend: str) -> None:
        self.rows_in: np.ndarray = np.zeros((1, n_res, n_fft), dtype)
        self.cols_in: np.ndarray = np.zeros((k, n_fft, m), dtype)
        scratch: np.ndarray = np.zeros(n_fft * max(n_res, k * m), dtype)
        self.rows_out = scratch[: n_res * n_fft].reshape(1, n_res, n_fft)
        self.cols_out_t = scratch[: k * n_fft * m].reshape(k, m, n_fft)
        self.focal: np.ndarray = np.zeros((k, m, m), dtype)
        self.rows = planned_fft(self.rows_in, self.rows_out, (2,), forward=True, backend=backend)
        self.cols = planned_fft(self.cols_in, self.cols_out_t.transpose(0, 2, 1), (1,), forward=True, backend=backend)
        self.inverse = planned_fft(self.focal, self.focal, (1, 2), forward=False, backend=backend)
        self.rows_in[...] = 0  # planning may have written into the buffers
        self.cols_in[...] = 0


def _place(image: np.ndarray, y0: float, x0: float, shape: tuple[int, int]) -> np.ndarray:
    """``image`` (n, n) pixel averages placed with its lower corner at (y0, x0) [pixels] on a
    zero periodic frame of ``shape`` (indices wrap), linearly resampled (the fraction of each
    pixel it covers)."""

    def axis(origin: float, n: int, size: int) -> np.ndarray:
        k = int(np.floor(origin + 1e-9))
        frac = origin - k
        w = np.zeros((size, n))  # w[pixel, image column]
        cols = np.arange(n)
        for off, weight in ((0, 1.0 - frac), (1, frac)):
            if weight > 1e-12:
                np.add.at(w, ((k + cols + off) % size, cols), weight)
        return w

    n = image.shape[0]
    return axis(y0, n, shape[0]) @ image @ axis(x0, n, shape[1]).T


# ---------------------------------------------------------------------- signals
class PyramidSignal:
    """Turn per-band detector frames into WFS signals.

    ``kind="intensities"`` (full-frame): the frame normalised by its total counts inside the
    pupil footprints minus the same for the reference frame, on the footprint pixels,
    ``s = I / sum(I) - I0 / sum(I0)`` (Verinaud 2004; OOPAO's ``fullFrame``). It keeps all the
    information the detector has and needs no pupil registration between the four images.

    ``kind="slopes"``: the classical pyramid slopes on the valid subapertures,
    ``Sx = (I_00 + I_10 - I_01 - I_11) / <I>``, ``Sy = (I_00 + I_01 - I_10 - I_11) / <I>``, with
    ``<I>`` the mean over valid subapertures of the sum of the four images (global normalisation),
    minus the reference slopes.

    Parameters
    ----------
    pyramid : Pyramid
        Provides the detector geometry.
    reference : ndarray, shape (n_band, ny, nx)
        Frames for a flat wavefront (any scale: signals are flux-normalised).
    kind : {"intensities", "slopes"}
    """

    def __init__(self, pyramid: Pyramid, reference: np.ndarray, kind: str = "intensities") -> None:
        if kind not in ("intensities", "slopes"):
            raise ValueError(f"pyramid.signal: must be 'intensities' or 'slopes', got {kind!r}")
        if kind == "slopes" and pyramid.images_overlap:
            raise ValueError(
                "pyramid.signal: 'slopes' needs separated pupil images; the pupil images overlap "
                "(flattened pyramid), use 'intensities'"
            )
        self.kind = kind
        self._pyramid = pyramid
        g = pyramid.geometry
        reference = np.asarray(reference, dtype=float)
        if kind == "intensities":
            self.valid = pyramid.pupil_footprint()  # (ny, nx)
        else:
            f = g.n_res // g.n_pixels
            self.valid = pyramid.pupil.reshape(g.n_pixels, f, g.n_pixels, f).mean(axis=(1, 3)) > 0.5
        self.reference = np.zeros(reference.shape[:-2] + (self.n_signals,))
        self.reference = self.compute(reference)  # the raw reference signal, subtracted from now on

    @property
    def n_signals(self) -> int:
        """Signal length per band."""
        n = int(self.valid.sum())
        return n if self.kind == "intensities" else 2 * n

    def compute(self, frames: np.ndarray) -> np.ndarray:
        """Signals of detector frames.

        Parameters
        ----------
        frames : ndarray, shape (..., ny, nx)
            Counts (or intensities) per band.

        Returns
        -------
        ndarray, shape (..., n_signals)
            Signal minus the reference signal (dimensionless).
        """
        frames = np.asarray(frames)
        if self.kind == "intensities":
            pix = frames[..., self.valid]
            total = pix.sum(axis=-1, keepdims=True)
            s = pix / np.where(total > 0, total, 1.0)
        else:
            q = self._pyramid.quadrants(frames)[..., self.valid]  # (..., 2, 2, n_valid)
            total = q.sum(axis=(-3, -2))
            norm = total.mean(axis=-1, keepdims=True)
            norm = np.where(norm > 0, norm, 1.0)
            sx = (q[..., 0, 0, :] + q[..., 1, 0, :] - q[..., 0, 1, :] - q[..., 1, 1, :]) / norm
            sy = (q[..., 0, 0, :] + q[..., 0, 1, :] - q[..., 1, 0, :] - q[..., 1, 1, :]) / norm
            s = np.concatenate([sx, sy], axis=-1)
        return s - self.reference
