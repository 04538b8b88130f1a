"""Slow ADC rotation control from the chromatic tilt of the per-band reconstructions.

Paper Sec. "Atmospheric Dispersion Correction": "Residual dispersion will be seen as wavelength
dependent tilt by the polychromatic PWFS. This information can be used to provide slow ADC
rotation control feedback." The fast loop nulls the (combined) tip/tilt; what it leaves is the
*chromatic* part, the per-band tilt minus the band mean::

    theta_b       = T^T c_b                          (per-band tilt [rad], T the modes' tilts)
    Delta theta_b = theta_b - mean_b(theta_b)        (chromatic tilt, shape (n_band, 2))
    e             = <K, Delta theta> / <K, K>        (rotation error estimate [rad])
    phi_{j+1}     = phi_j - g e_j                    (integrator, every ``period`` frames)

``K`` (n_band, 2) is the measured response of ``Delta theta`` to the ADC rotation
(:func:`calibrate_rotation_response`: a push-pull of the ADC rotation on a diffraction-limited
source, as any interaction matrix), so the loop's sign and scale include the sensor's tilt
response to dispersed PSFs. With ``0 < g < 2`` the error decays as ``(1 - g)^j``; with the sign
of ``g`` flipped it grows as ``(1 + g)^j`` (the tests check both).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..optics.adc import AtmosphericDispersion

__all__ = ["mode_tilts", "chromatic_tilt", "calibrate_rotation_response", "ADCFeedback"]


def mode_tilts(modes: np.ndarray, pupil_indices: np.ndarray, resolution: int, pixel_scale: float, weights: np.ndarray | None = None) -> np.ndarray:
    """Tip/tilt content of each mode: the least-squares OPD gradient over the pupil.

    Parameters
    ----------
    modes : ndarray, shape (n_pupil_px, n_mode)
        Modal OPD per unit coefficient on the pupil pixels [m per unit].
    pupil_indices : ndarray, shape (n_pupil_px,)
        Flat indices of those pixels on the (resolution, resolution) grid.
    resolution : int
    pixel_scale : float
        Pupil pixel size [m].
    weights : ndarray, shape (n_pupil_px,), optional
        Pupil transmission of the pixels (default uniform).

    Returns
    -------
    ndarray, shape (n_mode, 2)
        (d OPD/dx, d OPD/dy) per unit coefficient [rad of wavefront tilt per unit].
    """
    iy, ix = np.divmod(np.asarray(pupil_indices), resolution)
    x = (ix - ix.mean()) * pixel_scale
    y = (iy - iy.mean()) * pixel_scale
    w = np.ones(x.size) if weights is None else np.asarray(weights, float)
    design = np.stack([x, y, np.ones_like(x)], axis=1) * np.sqrt(w)[:, None]  # (n_px, 3)
    coef, *_ = np.linalg.lstsq(design, np.asarray(modes) * np.sqrt(w)[:, None], rcond=None)
    return coef[:2].T


def chromatic_tilt(c_band: np.ndarray, tilts: np.ndarray) -> np.ndarray:
    """Per-band tilt minus its band mean, shape (..., n_band, 2) [rad].

    ``c_band`` (..., n_band, n_mode) modal coefficients per band; ``tilts`` (n_mode, 2) from
    :func:`mode_tilts`.
    """
    theta = np.asarray(c_band) @ tilts  # (..., n_band, 2)
    return theta - theta.mean(axis=-2, keepdims=True)


def calibrate_rotation_response(
    band_tilts: Callable[[], np.ndarray],
    dispersion: AtmosphericDispersion,
    apply: Callable[[], None],
    step: float = np.radians(0.5),
) -> np.ndarray:
    """Response ``K = d Delta theta / d phi`` (n_band, 2) by a push-pull of the ADC rotation.

    Parameters
    ----------
    band_tilts : callable
        Returns the chromatic tilt (n_band, 2) [rad] measured now (noise-free, flat wavefront).
    dispersion : AtmosphericDispersion
        Its ``rotation`` is pushed and pulled by ``step`` [rad] and restored.
    apply : callable
        Puts ``dispersion`` into the sensor (e.g. ``dispersion.apply(pyramid, D)``).
    """
    phi0 = dispersion.rotation
    out = []
    for sign in (1.0, -1.0):
        dispersion.rotation = phi0 + sign * step
        apply()
        out.append(band_tilts())
    dispersion.rotation = phi0
    apply()
    return (out[0] - out[1]) / (2 * step)


class ADCFeedback:
    """Integrator on the ADC rotation, driven by the chromatic tilt (module docstring).

    Call it every frame with the per-band coefficients (``step_hook`` of
    :class:`~polypwfs.simulation.loop.ClosedLoop` has the right signature); every ``period``
    frames it averages the estimates, updates ``dispersion.rotation`` and calls ``apply``.

    Parameters
    ----------
    dispersion : AtmosphericDispersion
    tilts : ndarray, shape (n_mode, 2)
        From :func:`mode_tilts`.
    response : ndarray, shape (n_band, 2)
        From :func:`calibrate_rotation_response`.
    gain : float
        Integrator gain (negative: the sign flipped, a divergent loop).
    period : int
        Frames per update.
    apply : callable
        Puts the new rotation into the sensor.
    """

    def __init__(self, dispersion: AtmosphericDispersion, tilts: np.ndarray, response: np.ndarray, *,
                 gain: float = 0.5, period: int = 50, apply: Callable[[], None]) -> None:
        response = np.asarray(response, dtype=float)
        norm = float(np.sum(response**2))
        if norm <= 0:
            raise ValueError("adc feedback: the chromatic tilt does not respond to the ADC rotation (K = 0)")
        if period < 1:
            raise ValueError(f"adc feedback: period must be >= 1 frame, got {period}")
        self.dispersion = dispersion
        self.tilts = np.asarray(tilts, dtype=float)
        self.response = response
        self._norm = norm
        self.gain = float(gain)
        self.period = int(period)
        self.apply = apply
        self._sum = 0.0
        self._n = 0
        self.history: list[tuple[int, float, float]] = []  # (frame, rotation [rad], error estimate [rad])

    def rotation_error(self, c_band: np.ndarray) -> float:
        """Estimate ``e`` [rad] of one frame's per-band coefficients (n_band, n_mode)."""
        return float(np.sum(self.response * chromatic_tilt(c_band, self.tilts)) / self._norm)

    def __call__(self, t: int, system, c_band: np.ndarray, c_poly, photons, command) -> None:
        self._sum += self.rotation_error(c_band)
        self._n += 1
        if self._n == self.period:
            e = self._sum / self._n
            self.dispersion.rotation -= self.gain * e
            self.apply()
            self.history.append((t, self.dispersion.rotation, e))
            self._sum, self._n = 0.0, 0
