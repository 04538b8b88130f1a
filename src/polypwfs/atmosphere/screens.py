"""Frozen-flow von Karman phase screens of unlimited length, and the multi-layer atmosphere.

One layer is a :class:`FrozenFlowScreen`: a square buffer of ``m = n + 2a`` pixels (``n`` the
output grid, ``a = 3`` the half-width of the interpolation kernel) holding the phase of one
von Karman realisation for r0 = 1 m (the phase scales as r0^(-5/6), so one buffer serves any
r0). It moves by any vector:

1. **Sub-pixel translation** by a separable Lanczos-3 kernel: the output is the buffer sampled
   at ``(i + c_y, j + c_x)`` with a fractional offset, i.e. two 1-D 6-tap passes. Bilinear
   interpolation is not used: at a half-pixel shift it keeps only 85% of the power at a quarter
   of the Nyquist frequency (the DM cut-off at 4 pixels per actuator) and 54% of the fitting-
   error variance on the grid; Lanczos-3 keeps 101.4% at the cut-off and 92% of the fitting
   variance at the worst offset (96% averaged over offsets). See ``docs/atmosphere.md``.
2. **Extrusion** when the offset leaves its 2-pixel range: a new edge row or column is drawn
   from the exact conditional Gaussian distribution given a stencil of existing points
   (Assemat et al. 2006): ``x = A z + B beta``, ``A = C_xz C_zz^-1``,
   ``B B^T = C_xx - A C_zx``, ``beta ~ N(0, 1)``. The stencil is the two rows next to the edge,
   in full, plus sparse rows at distances 4, 8, 16, ... pixels (spacing growing with distance)
   so that the large scales are conditioned too (Fried & Clark 2008 make the same point).
   Because von Karman turbulence is isotropic and the buffer square, one pair ``(A, B)`` serves
   the four edges (views of the buffer flipped/transposed), and any wind direction works.

The initial buffer is cut from a larger FFT screen with Lane et al. (1992) subharmonics, then
"burnt in" by extruding ``8 m`` columns (:data:`BURN_IN_BUFFERS`), so the statistics at t = 0
are those of the extrusion process at any later time: no transient when the first extrusions
arrive, and none of the FFT screen's large-scale deficit (which reaches 13% in D(0.1 m) for
L0 = 1e6 m on a 7 m grid).

The :class:`Atmosphere` sums the layers: OPD = sum_l sqrt(f_l) phi_l(r0) * 500 nm / (2 pi),
each layer's phase generated at the full r0 so that the sum has Fried parameter r0.

Array convention: ``opd[i, j]`` is at ``y = i * pixel_scale``, ``x = j * pixel_scale``. A layer
with direction theta moves towards (cos theta, sin theta): phi(x, t + dt) = phi(x - v dt, t).

References
----------
- Assemat, Wilson & Gendron (2006), Opt. Express 14, 988: infinite screens by extrusion.
- Fried & Clark (2008), JOSA A 25, 463: extruding Kolmogorov-type phase screens.
- Lane, Glindemann & Dainty (1992), Waves Random Media 2, 209: FFT screens, subharmonics.
- Turner (1990), Graphics Gems: Lanczos resampling kernel.
"""

from __future__ import annotations

import copy as _copy
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy import fft as sp_fft
from scipy import linalg
from scipy.linalg import blas

from .profiles import Layer, layers_from_config
from .turbulence import (
    REFERENCE_WAVELENGTH,
    von_karman_covariance,
    von_karman_psd,
    von_karman_structure_function,
)

if TYPE_CHECKING:
    from ..config import AtmosphereConfig, TelescopeConfig

__all__ = [
    "Layer",
    "BURN_IN_BUFFERS",
    "KERNEL_HALF_WIDTH",
    "lanczos_weights",
    "fourier_phase_screen",
    "extrusion_stencil",
    "ExtrusionOperator",
    "extrusion_operator",
    "FrozenFlowScreen",
    "Atmosphere",
]

BURN_IN_BUFFERS = 8
"""Burn-in of a new layer: buffer lengths extruded along x before t = 0.

The FFT initial screen lacks large-scale power, and the extrusion process, which recovers it,
remembers its initial state over several buffer lengths (large scales of Kolmogorov-like
spectra converge slowly). Measured on a 70-pixel buffer (3.5 m, FFT grid 7 m, 1000
realisations): after 1 buffer D(2 m) along x is 3-6% below its converged value for L0 = 25 m,
D(0.1 m) 5% below for L0 = 1e6 m; after 6-8 buffers the statistics no longer change (the state
has forgotten the FFT screen). Cost: 8 m extrusions per layer, ~0.1 s at 200 pixels.
"""

_SCRATCH_ROWS = 16

KERNEL_HALF_WIDTH = 3
"""Half-width ``a`` of the Lanczos interpolation kernel [pixels]; the kernel has ``2a`` taps."""


def lanczos_weights(t: float, a: int = KERNEL_HALF_WIDTH) -> np.ndarray:
    """Lanczos-``a`` weights to sample a 1-D signal at the fractional position ``t``.

    The interpolated value at ``j0 + t`` (``0 <= t < 1``) is ``sum_k w[k] s[j0 - a + 1 + k]``,
    with ``w[k] = L(t - (k - a + 1))``, ``L(x) = sinc(x) sinc(x / a)`` for ``|x| < a``,
    normalised so that ``sum(w) = 1`` (a constant is reproduced exactly). ``t = 0`` gives
    ``w = [0, .., 1, .., 0]`` exactly, so integer shifts are exact.

    Parameters
    ----------
    t : float
        Fractional position in [0, 1).
    a : int
        Kernel half-width.

    Returns
    -------
    numpy.ndarray, shape (2a,)
    """
    if t == 0.0:
        # np.sinc(k) is ~1e-17, not 0, at integers: make integer shifts bit-exact
        w = np.zeros(2 * a)
        w[a - 1] = 1.0
        return w
    x = t - np.arange(-a + 1, a + 1, dtype=float)
    w = np.sinc(x) * np.sinc(x / a)
    return w / w.sum()


def fourier_phase_screen(
    n: int,
    pixel_scale: float,
    r0: float,
    L0: float,
    rng: np.random.Generator,
    n_subharmonics: int = 3,
) -> np.ndarray:
    """Periodic FFT von Karman phase screen with Lane et al. (1992) subharmonics.

    phi(x) = Re sum_f c_f exp(2 pi i f.x), c_f = (a + i b) sqrt(W(f)) df, a, b ~ N(0, 1), on the
    FFT frequencies (df = 1 / (n pixel_scale), f = 0 excluded), plus, for each level
    p = 1..n_subharmonics, the 8 frequencies of a 3 x 3 grid of pitch df / 3^p around the
    origin (centre excluded) with weights sqrt(W(f)) df / 3^p. ``W`` is
    :func:`~polypwfs.atmosphere.turbulence.von_karman_psd`.

    Parameters
    ----------
    n : int
        Grid size [pixels]; the screen is periodic with period ``n`` (use a window of at most
        half of it).
    pixel_scale : float
        Pixel size [m].
    r0 : float
        Fried parameter at 500 nm [m].
    L0 : float
        Outer scale [m].
    rng : numpy.random.Generator
        Source of randomness.
    n_subharmonics : int
        Number of subharmonic levels.

    Returns
    -------
    numpy.ndarray, shape (n, n)
        Phase [rad at 500 nm].
    """
    df = 1.0 / (n * pixel_scale)
    f1 = np.fft.fftfreq(n, pixel_scale)
    amp = np.sqrt(von_karman_psd(np.hypot(f1[None, :], f1[:, None]), r0, L0)) * df
    amp[0, 0] = 0.0
    coef = (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))) * amp
    screen = sp_fft.ifft2(coef, norm="forward").real

    # subharmonics: phi_LF = Re(E^T C E) with E[k, x] = exp(2 pi i f_k x), f_k = (-1, 0, 1) df/3^p
    x = np.arange(n) * pixel_scale
    for p in range(1, n_subharmonics + 1):
        dfp = df / 3.0**p
        fk = np.array([-1.0, 0.0, 1.0]) * dfp
        e = np.exp(2j * np.pi * fk[:, None] * x[None, :])  # (3, n)
        w = np.sqrt(von_karman_psd(np.hypot(fk[None, :], fk[:, None]), r0, L0)) * dfp
        w[1, 1] = 0.0
        c = (rng.standard_normal((3, 3)) + 1j * rng.standard_normal((3, 3))) * w  # c[ky, kx]
        screen += (e.T @ c @ e).real
    return screen


def extrusion_stencil(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Stencil of existing points that conditions a new edge row of an ``m x m`` buffer.

    The new row sits at row index -1 (just outside row 0). The stencil is rows 0 and 1 in full
    (all ``m`` columns) plus rows ``d = 3, 7, 15, ...`` (distance ``d + 1 = 4, 8, 16, ...`` pixels
    from the new row, while ``d < m``) sampled every ``(d + 1) / 4`` columns, last column
    included. The far rows pin down the large scales, which the near rows cannot.

    Returns
    -------
    rows, cols : numpy.ndarray of int, shape (n_stencil,)
        Buffer indices of the stencil points, for the orientation "new row above row 0".
    """
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    all_cols = np.arange(m)
    for d in (0, 1):
        rows.append(np.full(m, d))
        cols.append(all_cols)
    d = 3
    while d < m:
        step = max(1, (d + 1) // 4)
        c = np.unique(np.append(np.arange(0, m, step), m - 1))
        rows.append(np.full(c.size, d))
        cols.append(c)
        d = 2 * d + 1
    return np.concatenate(rows), np.concatenate(cols)


@dataclass(frozen=True)
class ExtrusionOperator:
    """Conditional-Gaussian extrusion of one new edge row (Assemat et al. 2006).

    ``new_row = A @ buffer[rows, cols] + B @ beta``, ``beta ~ N(0, 1)`` of length ``m``, for the
    orientation "new row above row 0"; the other edges use flipped/transposed views.
    Phases for r0 = 1 m [rad at 500 nm].

    Attributes
    ----------
    m : int
        Buffer size [pixels].
    rows, cols : numpy.ndarray of int, shape (n_stencil,)
        Stencil indices (:func:`extrusion_stencil`).
    A : numpy.ndarray, shape (m, n_stencil)
        Conditional-mean operator C_xz C_zz^-1.
    B : numpy.ndarray, shape (m, m)
        Square root of the conditional covariance C_xx - A C_zx (lower-triangular Cholesky
        factor, or eigen-square-root if that is numerically semi-definite).
    """

    m: int
    rows: np.ndarray
    cols: np.ndarray
    A: np.ndarray
    B: np.ndarray


@lru_cache(maxsize=8)
def extrusion_operator(m: int, pixel_scale: float, L0: float) -> ExtrusionOperator:
    """Build (and cache) the :class:`ExtrusionOperator` of an ``m x m`` buffer.

    The covariance C = B(0) - D/2 (``D`` the von Karman structure function,
    :func:`~polypwfs.atmosphere.turbulence.von_karman_structure_function`, r0 = 1 m) is split as
    C = K + b 1 1^T with K = kappa - D/2 positive definite and kappa ~ max(D) << B(0), and the
    rank-one piston part b = B(0) - kappa is handled exactly (Sherman-Morrison: the
    conditional mean and covariance take the ordinary-kriging form). Solving with C
    directly loses digits as L0 grows (cond(C_zz) ~ 1e6 at L0 = 25 m, 4e10 at 1e4 m); K stays
    at ~1e7, so large outer scales (up to the Kolmogorov limit) are accurate.

    Parameters
    ----------
    m : int
        Buffer size [pixels].
    pixel_scale : float
        Pixel size [m].
    L0 : float
        Outer scale [m].
    """
    rows, cols = extrusion_stencil(m)
    # points: new row (-1, 0..m-1) first, then the stencil; coordinates in metres
    py = np.concatenate([np.full(m, -1.0), rows.astype(float)]) * pixel_scale
    px = np.concatenate([np.arange(m, dtype=float), cols.astype(float)]) * pixel_scale
    half_d = 0.5 * von_karman_structure_function(
        np.hypot(py[:, None] - py[None, :], px[:, None] - px[None, :]), 1.0, L0
    )
    b0 = float(von_karman_covariance(np.zeros(1), 1.0, L0)[0])
    kappa = min(2.0 * float(half_d.max()), b0)
    while True:
        try:
            cho = linalg.cho_factor(kappa - half_d[m:, m:], lower=True)
            break
        except linalg.LinAlgError:
            if kappa == b0:  # C_zz itself is not positive definite: cannot happen for valid input
                raise
            kappa = min(2.0 * kappa, b0)
    # C = K + b 1 1^T: with u = K^-1 1, s = 1^T u, gamma = b / (1 + b s), W = K_xz K^-1 and
    # e = 1 - W 1,  A = W + gamma e u^T  and  C_xx - A C_zx = K_xx - W K_zx + gamma e e^T
    # (ordinary kriging as b -> inf); no intermediate is of size B(0).
    b = b0 - kappa
    k_xx, k_xz = kappa - half_d[:m, :m], kappa - half_d[:m, m:]
    u = linalg.cho_solve(cho, np.ones(half_d.shape[0] - m))
    gamma = b / (1.0 + b * u.sum())
    W = linalg.cho_solve(cho, k_xz.T).T
    e = 1.0 - W.sum(axis=1)
    A = W + gamma * np.outer(e, u)
    cond = k_xx - W @ k_xz.T + gamma * np.outer(e, e)
    cond = 0.5 * (cond + cond.T)
    try:
        B = linalg.cholesky(cond, lower=True)
    except linalg.LinAlgError:
        evals, evecs = linalg.eigh(cond)
        B = evecs * np.sqrt(np.clip(evals, 0.0, None))
    return ExtrusionOperator(m=m, rows=rows, cols=cols, A=A, B=B)


# views of the buffer in which the new row goes "above row 0", for each edge
_EDGE_VIEWS = {
    "y_low": lambda b: b,
    "y_high": lambda b: b[::-1],
    "x_low": lambda b: b.T,
    "x_high": lambda b: b.T[::-1],
}


class FrozenFlowScreen:
    """One frozen-flow von Karman layer of unlimited extent, for r0 = 1 m.

    Holds an ``(m, m)`` buffer, ``m = n_pixels + 2 a``, and the fractional sampling offsets
    ``(c_y, c_x)``, kept in ``[a - 1, a + 1)`` by extruding a new edge row/column whenever a
    translation pushes them out. The output grid ``(n_pixels, n_pixels)`` samples the buffer at
    ``(i + c_y, j + c_x)`` with the Lanczos kernel.

    Parameters
    ----------
    n_pixels : int
        Output grid size [pixels].
    pixel_scale : float
        Pixel size [m].
    L0 : float
        Outer scale [m].
    rng : numpy.random.Generator
        Source of randomness (initial screen and every extrusion); owned by this screen.

    Attributes
    ----------
    m : int
        Buffer size [pixels].
    n_extrusions : int
        Rows/columns extruded since construction (burn-in excluded).
    """

    def __init__(self, n_pixels: int, pixel_scale: float, L0: float, rng: np.random.Generator):
        a = KERNEL_HALF_WIDTH
        self.n_pixels = int(n_pixels)
        self.pixel_scale = float(pixel_scale)
        self.L0 = float(L0)
        self.m = self.n_pixels + 2 * a
        self._rng = rng
        self._op = extrusion_operator(self.m, self.pixel_scale, self.L0)
        n_fft = sp_fft.next_fast_len(2 * self.m)
        screen = fourier_phase_screen(n_fft, self.pixel_scale, 1.0, self.L0, rng)
        self._buf = np.ascontiguousarray(screen[: self.m, : self.m])
        self._scratch = np.empty((self.m + _SCRATCH_ROWS, self.m))
        self._stencil_flat = (self._op.rows + 1) * self.m + self._op.cols  # row i+1+r, col c
        self.n_extrusions = 0
        self._extrude("x_low", BURN_IN_BUFFERS * self.m)
        self._cx = float(a)
        self._cy = float(a)
        n, m = self.n_pixels, self.m
        self._work = np.zeros((n + 2 * a - 2) * m + n)  # x-pass result, flat rows of length m
        self.n_extrusions = 0

    # ------------------------------------------------------------------ motion
    def _extrude(self, edge: str, count: int) -> None:
        """Add ``count`` new rows/columns at ``edge`` (the opposite ones fall off)."""
        if count <= 0:
            return
        m, op = self.m, self._op
        if count > 4 * m:  # bound the scratch memory for very long moves
            for start in range(0, count, 4 * m):
                self._extrude(edge, min(4 * m, count - start))
            return
        view = _EDGE_VIEWS[edge](self._buf)
        # work on a tall scratch array (new rows above the old buffer) so that k extrusions
        # cost k small products and two copies, not k shifts of the whole buffer
        scratch = self._scratch if count <= _SCRATCH_ROWS else np.empty((count + m, m))
        scratch = scratch[: count + m]
        scratch[count:] = view
        innovation = self._rng.standard_normal((count, m)) @ op.B.T
        flat = scratch.reshape(-1)
        for i in range(count - 1, -1, -1):
            np.dot(op.A, flat.take(self._stencil_flat + i * m), out=scratch[i])
            scratch[i] += innovation[i]
        view[...] = scratch[:m]
        self.n_extrusions += count

    def translate(self, dx_px: float, dy_px: float) -> None:
        """Move the turbulence by ``(dx_px, dy_px)`` pixels (any size, any sign).

        After the call the output equals the previous output shifted by ``(+dy, +dx)``, with new
        turbulence entering on the upwind side: phi_new(x) = phi_old(x - d). The x extrusions
        of a call are made before its y extrusions.
        """
        lo, hi = KERNEL_HALF_WIDTH - 1.0, KERNEL_HALF_WIDTH + 1.0
        self._cx -= dx_px
        self._cy -= dy_px
        for axis, edges in (("_cx", ("x_low", "x_high")), ("_cy", ("y_low", "y_high"))):
            c = getattr(self, axis)
            if c < lo:
                k = int(np.ceil(lo - c))
                self._extrude(edges[0], k)
                setattr(self, axis, c + k)
            elif c >= hi:
                k = int(np.floor(c - hi)) + 1
                self._extrude(edges[1], k)
                setattr(self, axis, c - k)

    # ------------------------------------------------------------------ sampling
    def accumulate(self, acc: np.ndarray, weight: float) -> np.ndarray:
        """Add ``weight`` times the interpolated phase to ``acc``.

        Separable Lanczos interpolation as BLAS axpy calls on the flattened buffer: shifting a
        C-ordered ``(rows, m)`` array by ``k`` elements shifts its columns by ``k``, and the
        values that wrap into the next row land in columns ``>= n_pixels``, which are discarded.

        Parameters
        ----------
        acc : numpy.ndarray of float64, shape (n_pixels * m,)
            Accumulator, rows of length ``m``; only columns ``< n_pixels`` of the first
            ``n_pixels`` rows are meaningful.
        weight : float
            Scale [output unit per rad at 500 nm for r0 = 1 m].

        Returns
        -------
        numpy.ndarray
            ``acc`` (the same array, updated in place).
        """
        a = KERNEL_HALF_WIDTH
        n, m = self.n_pixels, self.m
        fx = int(np.floor(self._cx))
        fy = int(np.floor(self._cy))
        wx = lanczos_weights(self._cx - fx)
        wy = lanczos_weights(self._cy - fy) * weight
        src = self._buf.reshape(-1)
        base = (fy - a + 1) * m + (fx - a + 1)
        work = self._work
        n_x = work.size
        np.multiply(src[base : base + n_x], wx[0], out=work)
        for k in range(1, 2 * a):
            work = blas.daxpy(src, work, n=n_x, a=wx[k], offx=base + k)
        n_y = (n - 1) * m + n
        for k in range(2 * a):
            acc = blas.daxpy(work, acc, n=n_y, a=wy[k], offx=k * m)
        return acc

    def phase(self, r0: float = 1.0) -> np.ndarray:
        """The current phase on the output grid [rad at 500 nm] for Fried parameter ``r0`` [m].

        Returns
        -------
        numpy.ndarray, shape (n_pixels, n_pixels)
        """
        acc = self.accumulate(np.zeros(self.n_pixels * self.m), r0 ** (-5.0 / 6.0))
        return acc.reshape(self.n_pixels, self.m)[:, : self.n_pixels].copy()


class Atmosphere:
    """Multi-layer frozen-flow von Karman atmosphere on the pupil grid.

    OPD(x, t) = sum_l sqrt(f_l) phi_l(x - v_l t) * 500 nm / (2 pi), each phi_l a von Karman
    phase [rad at 500 nm] with the full r0 and outer scale L0, so that the sum has Fried
    parameter r0. The fractions are used normalised to sum to 1. On axis, layer altitudes do
    not enter.

    Parameters
    ----------
    layers : sequence of Layer
        The profile (:mod:`polypwfs.atmosphere.profiles`).
    r0 : float
        Fried parameter at 500 nm [m].
    L0 : float
        Outer scale [m].
    n_pixels : int
        Output grid size [pixels] (``telescope.resolution``).
    pixel_scale : float
        Pixel size [m] (``telescope.diameter / telescope.resolution``).
    rng : numpy.random.Generator
        Source of all randomness; one independent child generator is spawned per layer
        (``rng.spawn``), so a layer's realisation does not depend on the other layers.
    dtype : numpy dtype
        dtype of :meth:`opd` (computation is float64).

    Attributes
    ----------
    layers : tuple of Layer
        The profile, as given.
    L0 : float
        Outer scale [m].
    n_pixels : int
    pixel_scale : float
        Grid size [pixels] and pixel size [m].
    screens : tuple of FrozenFlowScreen
        One per layer, in the order of ``layers``.
    time : float
        Time advanced since construction [s].
    """

    def __init__(
        self,
        layers: Sequence[Layer],
        r0: float,
        L0: float,
        n_pixels: int,
        pixel_scale: float,
        rng: np.random.Generator,
        dtype=np.float64,
    ):
        if not layers:
            raise ValueError("Atmosphere: layers must contain at least one Layer")
        if not (r0 > 0 and np.isfinite(r0)):
            raise ValueError(f"Atmosphere: r0 = {r0} m must be > 0")
        if not (0 < L0 < np.inf):
            raise ValueError(
                f"Atmosphere: L0 = {L0} m must be finite and > 0 (use e.g. 1e4 m for Kolmogorov)"
            )
        if int(n_pixels) < 2:
            raise ValueError(f"Atmosphere: n_pixels = {n_pixels} must be >= 2")
        if not (pixel_scale > 0):
            raise ValueError(f"Atmosphere: pixel_scale = {pixel_scale} m must be > 0")
        self.layers = tuple(layers)
        self.L0 = float(L0)
        self.n_pixels = int(n_pixels)
        self.pixel_scale = float(pixel_scale)
        self.dtype = np.dtype(dtype)
        self.time = 0.0
        self._r0 = float(r0)
        fractions = np.array([layer.fraction for layer in self.layers])
        self._amplitudes = np.sqrt(fractions / fractions.sum())
        self._velocity_px = [
            tuple(v / self.pixel_scale for v in layer.velocity_m_s) for layer in self.layers
        ]
        self.screens = tuple(
            FrozenFlowScreen(self.n_pixels, self.pixel_scale, self.L0, child)
            for child in rng.spawn(len(self.layers))
        )
        self._acc = np.zeros(self.n_pixels * self.screens[0].m)

    @classmethod
    def from_config(
        cls,
        atm: "AtmosphereConfig",
        telescope: "TelescopeConfig",
        rng: np.random.Generator,
        dtype=np.float64,
    ) -> "Atmosphere":
        """Build from the ``atmosphere`` and ``telescope`` configuration sections.

        The grid is ``telescope.resolution`` pixels of ``telescope.pixel_scale``; the profile is
        :func:`~polypwfs.atmosphere.profiles.layers_from_config` (with the ``mean_wind_speed``
        rescaling).
        """
        return cls(
            layers_from_config(atm),
            r0=atm.r0,
            L0=atm.L0,
            n_pixels=telescope.resolution,
            pixel_scale=telescope.pixel_scale,
            rng=rng,
            dtype=dtype,
        )

    def copy(self) -> "Atmosphere":
        """An independent copy in the same state: buffers, sub-pixel offsets, time and random
        generators, so that advancing the copy gives bit for bit what advancing this one would.
        The extrusion operators (read-only, cached per grid) are shared, not copied."""
        memo = {id(screen._op): screen._op for screen in self.screens}
        return _copy.deepcopy(self, memo)

    @property
    def r0(self) -> float:
        """Fried parameter at 500 nm [m]. Setting it rescales every layer by (r0_old/r0_new)^(5/6):
        the same turbulence, stronger or weaker (no discontinuity in the flow)."""
        return self._r0

    @r0.setter
    def r0(self, value: float) -> None:
        if not (value > 0 and np.isfinite(value)):
            raise ValueError(f"Atmosphere.r0: {value} m must be > 0")
        self._r0 = float(value)

    def advance(self, dt: float) -> None:
        """Move every layer by v_l dt (sub-pixel, cumulative; any dt >= 0 [s])."""
        if dt < 0:
            raise ValueError(f"Atmosphere.advance: dt = {dt} s must be >= 0")
        for screen, (vx, vy) in zip(self.screens, self._velocity_px):
            screen.translate(vx * dt, vy * dt)
        self.time += dt

    def opd(self, out: np.ndarray | None = None) -> np.ndarray:
        """Optical path difference of the whole atmosphere now [m].

        Parameters
        ----------
        out : numpy.ndarray, shape (n_pixels, n_pixels), optional
            Destination (any float dtype); a new array of ``dtype`` if omitted.

        Returns
        -------
        numpy.ndarray, shape (n_pixels, n_pixels)
            OPD [m] over the square grid (apply the pupil mask downstream).
        """
        n = self.n_pixels
        scale = self._r0 ** (-5.0 / 6.0) * REFERENCE_WAVELENGTH / (2.0 * np.pi)
        acc = self._acc
        acc.fill(0.0)
        for screen, amp in zip(self.screens, self._amplitudes):
            acc = screen.accumulate(acc, amp * scale)
        if out is None:
            out = np.empty((n, n), dtype=self.dtype)
        elif out.shape != (n, n):
            raise ValueError(f"Atmosphere.opd: out has shape {out.shape}, expected {(n, n)}")
        out[...] = acc.reshape(n, -1)[:, :n]
        return out
