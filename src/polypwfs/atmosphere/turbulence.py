"""Von Karman turbulence statistics: phase PSD, covariance, structure function, r0(lambda).

All phases are in radians at 500 nm unless stated (r0 is quoted at 500 nm); multiply by
``500e-9 / (2 pi)`` to get OPD in metres. Spatial frequencies in cycles/m, distances in metres.

References
----------
- Conan, R. (2000), PhD thesis; Conan et al. (1995) JOSA A 12, 1559: von Karman covariance.
- Roddier, F. (1981), Prog. Opt. 19, 281: Kolmogorov structure function 6.88 (r/r0)^(5/3);
  coherence time tau0 = 0.314 r0 / v_bar.
- Greenwood, D. P. (1977), JOSA 67, 390: Greenwood frequency.
- Hudgin, R. H. (1977), JOSA 67, 393: fitting error of a corrector of pitch d,
  sigma^2 = k (d/r0)^(5/3).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import integrate
from scipy.special import gamma, kv

__all__ = [
    "REFERENCE_WAVELENGTH",
    "VK_PSD_CONSTANT",
    "von_karman_psd",
    "von_karman_covariance",
    "von_karman_structure_function",
    "kolmogorov_structure_function",
    "r0_at_wavelength",
    "phase_rad_to_opd",
    "fitting_error_variance",
    "fitting_error_coefficient",
    "effective_wind_speed",
    "coherence_time",
    "greenwood_frequency",
]

REFERENCE_WAVELENGTH = 500e-9
"""Wavelength [m] at which r0 and phase screens are quoted."""

VK_PSD_CONSTANT = (24.0 / 5.0 * gamma(6.0 / 5.0)) ** (5.0 / 6.0) * gamma(11.0 / 6.0) ** 2 / (
    2.0 * np.pi ** (11.0 / 3.0)
)
"""c in W(f) = c r0^(-5/3) (f^2 + L0^-2)^(-11/6); 0.022896."""


def von_karman_psd(f: np.ndarray, r0: float, L0: float) -> np.ndarray:
    """Von Karman phase power spectral density [rad^2 m^2] at 500 nm.

    W(f) = 0.022896 r0^(-5/3) (f^2 + 1/L0^2)^(-11/6), with ``f`` the modulus of the spatial
    frequency [cycles/m]. ``L0 = inf`` gives Kolmogorov.
    """
    f = np.asarray(f, dtype=float)
    return VK_PSD_CONSTANT * r0 ** (-5.0 / 3.0) * (f**2 + 1.0 / L0**2) ** (-11.0 / 6.0)


def von_karman_covariance(r: np.ndarray, r0: float, L0: float) -> np.ndarray:
    """Phase covariance B(r) [rad^2 at 500 nm] of von Karman turbulence (Conan 2000).

    B(r) = (L0/r0)^(5/3) 2^(-5/6) Gamma(11/6) / pi^(8/3) [24/5 Gamma(6/5)]^(5/6)
           (2 pi r / L0)^(5/6) K_(5/6)(2 pi r / L0)

    with the limit B(0) = (L0/r0)^(5/3) Gamma(11/6) Gamma(5/6) / (2 pi^(8/3)) [24/5 Gamma(6/5)]^(5/6).
    """
    r = np.asarray(r, dtype=float)
    pref = (L0 / r0) ** (5.0 / 3.0) * (24.0 / 5.0 * gamma(6.0 / 5.0)) ** (5.0 / 6.0) / np.pi ** (8.0 / 3.0)
    b0 = pref * gamma(11.0 / 6.0) * gamma(5.0 / 6.0) / 2.0
    x = 2.0 * np.pi * r / L0
    out = np.full(r.shape, b0)
    pos = x > 1e-10
    xp = x[pos]
    out[pos] = pref * 2 ** (-5.0 / 6.0) * gamma(11.0 / 6.0) * xp ** (5.0 / 6.0) * kv(5.0 / 6.0, xp)
    return out


def von_karman_structure_function(r: np.ndarray, r0: float, L0: float) -> np.ndarray:
    """Phase structure function D(r) = 2 (B(0) - B(r)), in rad^2 at 500 nm.

    For 2 pi r / L0 < 2 the difference is summed as a series (the Bessel-I expansion of
    x^(5/6) K_(5/6)(x)) so that it stays accurate for L0 >> r, where B(0) - B(r) would cancel.
    Tends to :func:`kolmogorov_structure_function` for L0 -> inf.
    """
    r = np.asarray(r, dtype=float)
    nu = 5.0 / 6.0
    pref = (L0 / r0) ** (5.0 / 3.0) * (24.0 / 5.0 * gamma(6.0 / 5.0)) ** (5.0 / 6.0) / np.pi ** (8.0 / 3.0)
    scale = 2.0 * pref * 2 ** (-5.0 / 6.0) * gamma(11.0 / 6.0)
    x = 2.0 * np.pi * r / L0
    out = np.empty(r.shape)
    small = x < 2.0
    xs = x[small]
    h = (xs / 2.0) ** 2
    s1 = np.zeros_like(xs)
    s2 = np.zeros_like(xs)
    term_k = np.ones_like(xs)
    for k in range(0, 30):
        if k > 0:
            term_k = term_k * h / k
            s1 += term_k / gamma(k + 1 - nu)
        s2 += term_k / gamma(k + 1 + nu)
    diff = np.pi / (2 * np.sin(nu * np.pi)) * (-(2**nu) * s1 + 2 ** (-nu) * xs ** (2 * nu) * s2)
    out[small] = scale * diff
    xl = x[~small]
    out[~small] = scale * (2 ** (nu - 1) * gamma(nu) - xl**nu * kv(nu, xl))
    return out


def kolmogorov_structure_function(r: np.ndarray, r0: float) -> np.ndarray:
    """Kolmogorov structure function D(r) = 6.88 (r/r0)^(5/3) [rad^2 at 500 nm]."""
    return 2.0 * (24.0 / 5.0 * gamma(6.0 / 5.0)) ** (5.0 / 6.0) * (np.asarray(r, float) / r0) ** (5.0 / 3.0)


def r0_at_wavelength(r0: float, wavelength: float | np.ndarray) -> float | np.ndarray:
    """Fried parameter at ``wavelength`` [m]: r0(lambda) = r0(500 nm) (lambda / 500 nm)^(6/5)."""
    return r0 * (np.asarray(wavelength) / REFERENCE_WAVELENGTH) ** (6.0 / 5.0)


def phase_rad_to_opd(phase: np.ndarray) -> np.ndarray:
    """Convert a phase [rad at 500 nm] to an optical path difference [m]."""
    return phase * (REFERENCE_WAVELENGTH / (2.0 * np.pi))


def fitting_error_variance(
    r0: float,
    pitch: float,
    L0: float = np.inf,
    cutoff: Literal["circular", "square"] = "circular",
    pixel_scale: float | None = None,
) -> float:
    """Phase variance [rad^2 at 500 nm] of the von Karman PSD outside the DM correction region.

    sigma^2 = integral of W(f) over the frequencies a DM of pitch ``d`` cannot correct:
    ``|f| > 1/(2d)`` (``cutoff="circular"``) or ``max(|f_x|, |f_y|) > 1/(2d)`` (``"square"``, a
    square actuator grid). Integrated numerically in polar coordinates over one eighth of the
    plane (the region has the 8-fold symmetry of the square), radial integral of W(f) f first.
    For Kolmogorov (``L0 = inf``) it is k (d/r0)^(5/3) with k from
    :func:`fitting_error_coefficient`.

    Parameters
    ----------
    r0 : float
        Fried parameter at 500 nm [m].
    pitch : float
        DM actuator pitch d [m].
    L0 : float
        Outer scale [m].
    cutoff : {"circular", "square"}
        Shape of the correction region.
    pixel_scale : float, optional
        If given, only frequencies inside the Nyquist square ``max(|f_x|, |f_y|) < 1/(2 p)`` of a
        grid of pixel ``p`` [m] count: the part of the fitting error a simulation on that grid can
        hold. Must be smaller than ``pitch``.

    Returns
    -------
    float
        sigma^2 [rad^2 at 500 nm].
    """
    if cutoff not in ("circular", "square"):
        raise ValueError(f"fitting_error_variance: cutoff must be 'circular' or 'square' (got {cutoff!r})")
    if pixel_scale is not None and not pixel_scale < pitch:
        raise ValueError(f"fitting_error_variance: pixel_scale {pixel_scale} m must be < pitch {pitch} m")
    fc = 0.5 / pitch
    f_nyq = np.inf if pixel_scale is None else 0.5 / pixel_scale

    def radial(theta: float) -> float:
        lo = fc / np.cos(theta) if cutoff == "square" else fc
        hi = f_nyq / np.cos(theta)
        if hi <= lo:
            return 0.0
        val, _ = integrate.quad(
            lambda f: von_karman_psd(f, r0, L0) * f, lo, hi, epsabs=0.0, epsrel=1e-10, limit=200
        )
        return val

    val, _ = integrate.quad(radial, 0.0, np.pi / 4, epsabs=0.0, epsrel=1e-10, limit=200)
    return 8.0 * val


def fitting_error_coefficient(cutoff: Literal["circular", "square"] = "circular") -> float:
    """k in sigma^2 = k (d/r0)^(5/3) for Kolmogorov turbulence, by numeric integration of W(f).

    0.2740 for a circular correction region of radius 1/(2d) (closed form
    2 pi c (3/5) 2^(5/3), c = :data:`VK_PSD_CONSTANT`), 0.2313 for the square one.
    """
    return fitting_error_variance(1.0, 1.0, np.inf, cutoff)


def effective_wind_speed(fractions: np.ndarray, wind_speeds: np.ndarray) -> float:
    """Turbulence-weighted wind speed v_bar = [sum f_i v_i^(5/3) / sum f_i]^(3/5) [m/s].

    Parameters
    ----------
    fractions : array_like, shape (n_layer,)
        Cn2 fractions.
    wind_speeds : array_like, shape (n_layer,)
        Wind speeds [m/s].
    """
    f = np.asarray(fractions, dtype=float)
    v = np.asarray(wind_speeds, dtype=float)
    return float((np.sum(f * v ** (5.0 / 3.0)) / np.sum(f)) ** 0.6)


def coherence_time(r0: float, fractions: np.ndarray, wind_speeds: np.ndarray) -> float:
    """Coherence time tau0 [s] at 500 nm: D_phi(tau0) = 1 rad^2 for the temporal structure function.

    tau0 = 6.88^(-3/5) r0 / v_bar = 0.3141 r0 / v_bar (Roddier 1981), with v_bar from
    :func:`effective_wind_speed`. Scales as lambda^(6/5) like r0.
    """
    c = 2.0 * (24.0 / 5.0 * gamma(6.0 / 5.0)) ** (5.0 / 6.0)
    return float(c ** (-0.6) * r0 / effective_wind_speed(fractions, wind_speeds))


def greenwood_frequency(r0: float, fractions: np.ndarray, wind_speeds: np.ndarray) -> float:
    """Greenwood frequency f_G [Hz] at 500 nm (Greenwood 1977).

    f_G = [0.102 k^2 int Cn2 v^(5/3) dh]^(3/5) with r0^(-5/3) = 0.423 k^2 int Cn2 dh, i.e.
    f_G = (0.102 / 0.423)^(3/5) v_bar / r0 = 0.426 v_bar / r0 (= 0.134 / tau0).
    """
    return float((0.102 / 0.423) ** 0.6 * effective_wind_speed(fractions, wind_speeds) / r0)
