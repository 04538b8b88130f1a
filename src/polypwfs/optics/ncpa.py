"""Static non-common-path aberrations (NCPA) of the sensor path, per wavelength (paper Sec. 7.5).

Model. The science camera and the PWFS see the same residual OPD ``phi`` (atmosphere minus DM)
plus static aberrations of their own paths. Only the difference matters: with the DM set by
image sharpening so that the science path is flat (the Keck day-time procedure with a single-mode
fibre), the PWFS sees, at each of its wavelengths,

    Delta(x, lambda) = A(x) + D(x) kappa(lambda),      kappa(lambda) = (lambda_ref / lambda)^2 - 1

an achromatic part ``A`` (mirrors, any reflective optics) and a chromatic part ``D kappa`` from
refractive optics in the sensor path only (a dichroic, a compensating plate, the pyramid glass):
an element of thickness error ``t(x)`` adds ``(n(lambda) - 1) t(x)``, and with a Cauchy index
``n - 1 = a + b / lambda^2`` its part that varies with wavelength is ``b t(x) / lambda^2``, i.e.
``D kappa(lambda)`` up to a constant absorbed in ``A``. Both are expanded on the controlled modes
(coefficients in metres rms): ``A = sum_i a_i phi_i``, ``D = sum_i d_i phi_i``.

Offsets. The PWFS offsets are the signals measured on the diffraction-limited fibre with the DM at
the science-flat position, ``s_off,b = s_b(Delta)``; the loop then drives ``s_b - s_off,b`` to zero.
On sky the sensitivity of mode i in band b drops by the optical gain ``g_b,i`` (OG < 1), so the
loop null of one band is, to first order,

    g (x + Delta) = Delta    =>    x = Delta (1/g - 1)

with ``x`` the DM departure from the science-flat position, i.e. the static science-path error.
Measured from the DM position the loop would take without offsets (``x = -Delta``), the applied
NCPA correction is ``Delta / g``: over-applied by ``1/g`` (the paper: "any NCPA correction is
over-applied"). Scaling the modal offsets by an estimate of the optical gains,
``c_off,b = g_hat_b R_b s_off,b``, moves the null to ``x = Delta (g_hat/g - 1)``: zero for
``g_hat = g``. With several bands combined with weights ``w_b`` and compensation ``1/g_hat_b``
(:func:`~polypwfs.reconstruction.polychromatic.combine`) the null solves
``sum_b (w_b / g_hat_b) (g_b (x + Delta_b) - c_off,b) = 0`` mode by mode.

Chromatic NCPA on sky. At the loop's operating point the per-band reconstructions are
``c_b ~= g_b (x + Delta_b)``; the achromatic part of ``x + Delta_b`` is common to the bands, so

    delta_hat_b = c_b / g_hat_b - sum_b' w_b' c_b' / g_hat_b'  ~=  Delta_b - sum_b' w_b' Delta_b'

estimates the chromatic part of the NCPA from the per-band reconstructions alone (the
achromatic part needs the science camera). The optical gains have to be known for it too: with
``g_hat = 1`` the chromatic OG differences masquerade as chromatic NCPA.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "cauchy_chromatic_factor",
    "ChromaticNCPA",
    "sensor_path_signals",
    "static_loop_null",
    "chromatic_ncpa_estimate",
]


def cauchy_chromatic_factor(wavelengths: np.ndarray, reference_wavelength: float) -> np.ndarray:
    """``kappa(lambda) = (lambda_ref / lambda)^2 - 1``: the wavelength dependence of the
    chromatic NCPA of a refractive element with a Cauchy index (module docstring); 0 at the
    reference wavelength. Shape of ``wavelengths``."""
    return (reference_wavelength / np.asarray(wavelengths, dtype=float)) ** 2 - 1.0


@dataclass(frozen=True)
class ChromaticNCPA:
    """Static sensor-path aberration ``A + D kappa(lambda)`` on a modal basis.

    Attributes
    ----------
    achromatic : ndarray, shape (n_mode,)
        Coefficients ``a_i`` of the achromatic part [m rms].
    chromatic : ndarray, shape (n_mode,)
        Coefficients ``d_i`` of the chromatic part [m rms per unit kappa].
    reference_wavelength : float
        Wavelength [m] at which the chromatic part vanishes.
    """

    achromatic: np.ndarray
    chromatic: np.ndarray
    reference_wavelength: float

    def __post_init__(self) -> None:
        a, d = np.asarray(self.achromatic, float), np.asarray(self.chromatic, float)
        if a.shape != d.shape or a.ndim != 1:
            raise ValueError(f"ncpa: achromatic {a.shape} and chromatic {d.shape} must be 1-D arrays of one length (n_mode)")
        if not self.reference_wavelength > 0:
            raise ValueError(f"ncpa.reference_wavelength: must be > 0 m, got {self.reference_wavelength}")
        object.__setattr__(self, "achromatic", a)
        object.__setattr__(self, "chromatic", d)

    @classmethod
    def random(
        cls,
        n_mode: int,
        achromatic_rms: float,
        chromatic_rms: float,
        reference_wavelength: float,
        rng: np.random.Generator,
        *,
        radial_order: np.ndarray,
        power: float = 2.0,
        first_mode: int = 2,
    ) -> "ChromaticNCPA":
        """NCPA with a power-law spectrum over the modes: variance of mode i ~ (n_i + 1)^-power.

        ``achromatic_rms`` is the rms of ``A`` [m]; ``chromatic_rms`` the rms of ``D`` [m] (the
        chromatic OPD at wavelength lambda is ``kappa(lambda)`` times it). Modes below
        ``first_mode`` (tip and tilt by default, handled by the tip-tilt loop) are zero.
        """
        scale = (np.asarray(radial_order, float) + 1.0) ** (-power / 2)
        scale[:first_mode] = 0.0

        def draw(rms: float) -> np.ndarray:
            c = rng.standard_normal(n_mode) * scale
            return c * (rms / np.sqrt(np.sum(c * c))) if rms > 0 else np.zeros(n_mode)

        return cls(draw(achromatic_rms), draw(chromatic_rms), reference_wavelength)

    def coefficients(self, wavelengths: np.ndarray) -> np.ndarray:
        """Modal coefficients at each wavelength [m rms], shape (n_wavelength, n_mode)."""
        kappa = cauchy_chromatic_factor(wavelengths, self.reference_wavelength)
        return self.achromatic[None, :] + kappa[:, None] * self.chromatic[None, :]

    def opd(self, maps: np.ndarray, wavelengths: np.ndarray) -> np.ndarray:
        """Sensor-path OPD at each wavelength [m], shape (n_wavelength, n_res, n_res).

        ``maps`` are the unit-rms modes, shape (n_mode, n_res, n_res).
        """
        return np.tensordot(self.coefficients(wavelengths), maps, axes=(1, 0))


def sensor_path_signals(sensor, opd: np.ndarray, static_opd: np.ndarray | None) -> np.ndarray:
    """Noise-free band signals of a :class:`~polypwfs.wfs.sensor.PolychromaticPWFS` whose path
    adds a per-wavelength static OPD.

    Parameters
    ----------
    sensor : PolychromaticPWFS
    opd : ndarray, shape ([n_batch,] n_res, n_res)
        Residual OPD common to every wavelength [m].
    static_opd : ndarray, shape (n_wavelength, n_res, n_res) or None
        Sensor-path OPD at each of the sensor's simulated wavelengths [m].

    Returns
    -------
    ndarray, shape ([n_batch,] n_band, n_signal)
    """
    opd = np.asarray(opd)
    inten = sensor.pyramid.intensities(opd, static_opd)
    expected = sensor.detector.expected_frame
    if opd.ndim == 2:
        frames = expected(inten, sensor.rates, sensor.exposure)
    else:
        frames = np.stack([expected(i, sensor.rates, sensor.exposure) for i in inten])
    return sensor.signal.compute(frames)


def static_loop_null(
    band_coefficients: Callable[[np.ndarray], np.ndarray],
    offsets: np.ndarray,
    weights: np.ndarray,
    gains: np.ndarray,
    *,
    n_mode: int,
    loop_gain: float = 1.0,
    tolerance: float = 1e-12,
    max_iterations: int = 60,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Static operating point of the loop with offsets: iterate the integrator to convergence.

    ``x <- x - k sum_b (w_b / g_b) (c_b(x) - c_off,b)`` (the engine's combination,
    :func:`~polypwfs.reconstruction.polychromatic.combine`, and integrator, without the delay,
    which does not move a static null) until the step is below ``tolerance``.

    Parameters
    ----------
    band_coefficients : callable
        ``c(x) -> (n_band, n_mode)``: time-averaged per-band reconstructions [m] with the DM
        displaced by the modal vector ``x`` [m] (e.g. averaged over residual screens).
    offsets : ndarray, shape (n_band, n_mode)
        Modal offsets ``c_off,b`` [m] (``R_b s_off,b``, possibly scaled by optical gains).
    weights, gains : ndarray, shape (n_band, n_mode)
        Band weights and the optical gains the combination compensates.
    n_mode : int
    loop_gain : float
        Integrator gain ``k``.

    Returns
    -------
    x : ndarray, shape (n_mode,)
        DM displacement at the null [m rms per mode].
    c_band : ndarray, shape (n_band, n_mode)
        Per-band reconstructions at the null [m].
    iterations : int
    """
    x = np.zeros(n_mode)
    for it in range(1, max_iterations + 1):
        c = band_coefficients(x)
        step = loop_gain * np.sum(weights / gains * (c - offsets), axis=0)
        x = x - step
        if np.sqrt(np.mean(step**2)) < tolerance:
            break
    return x, band_coefficients(x), it


def chromatic_ncpa_estimate(c_band: np.ndarray, weights: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Chromatic part of the NCPA from per-band reconstructions (module docstring).

    ``delta_hat_b = c_b / g_b - sum_b' w_b' c_b' / g_b'``.

    Parameters
    ----------
    c_band : ndarray, shape (..., n_band, n_mode)
        Time-averaged per-band reconstructions [m].
    weights, gains : ndarray, shape (n_band, n_mode)

    Returns
    -------
    ndarray, shape (..., n_band, n_mode) [m]
    """
    e = c_band / gains
    return e - np.sum(weights * e, axis=-2, keepdims=True)
