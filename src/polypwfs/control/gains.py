"""Modal gain optimisation of an integrator with a pure loop delay (Gendron & Lena 1994).

The loop of one modal coefficient, per frame t (all quantities in one unit, e.g. rad or m)::

    e_t = phi_t - m_t            residual (turbulence minus DM)
    y_t = e_t + n_t              measurement (OG-compensated) with noise n
    u_t = u_(t-1) + g y_t        integrator
    m_t = u_(t-d)                pure delay of d frames (a measurement of frame t reaches the
                                 DM at frame t + d; ``ControlConfig.delay``)

so the open-loop transfer is ``G(z) = g z^-d / (1 - z^-1)`` and

- rejection transfer  ``RTF(z) = e / phi = (1 - z^-1) / (1 - z^-1 + g z^-d)``,
- noise transfer      ``NTF(z) = -e / n = g z^-d / (1 - z^-1 + g z^-d)``.

The noise propagation ``p(g) = sum_k h_k^2`` (h the impulse response of the NTF) is the residual
variance per unit white measurement-noise variance; in closed form
``p(g) = g / (2 - g)`` for d = 1 and ``p(g) = g (1 + g) / ((1 - g)(2 + g))`` for d = 2
(``shared/reference/physics_checks.md``; derivation in ``docs/modal-gains.md``). The loop is
stable for ``0 < g < 2 sin(pi / (2 (2 d - 1)))`` (2 for d = 1, 1 for d = 2, 0.618 for d = 3).

Per mode, the optimal gain minimises (paper Sec. 5.6 "Polychromatic performance improvements",
after Gendron & Lena 1994)::

    sigma_res^2(g) = int_0^(f_s/2) |RTF(f, g)|^2 PSD_turb(f) df + p(g) sigma_noise^2

with ``PSD_turb`` the one-sided temporal PSD of the open-loop modal coefficient
(:func:`temporal_psd` from telemetry, or :func:`frozen_flow_modal_psd`) and ``sigma_noise^2``
the noise variance of the coefficient the loop integrates (for a polychromatic loop,
``reconstruction.noise.combined_variance``). The turbulence is treated as a sequence sampled at
the frame rate (``z = exp(2 pi i f / f_s)``; the WFS exposure average is not modelled). For an
uncompensated measurement with optical gain ``g_opt`` the loop gain seen by the mode is
``g g_opt``: optimise that effective gain with the compensated noise variance and divide by
``g_opt``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

__all__ = [
    "stability_limit",
    "rejection_transfer",
    "noise_transfer",
    "ntf_impulse_response",
    "noise_propagation",
    "residual_variance",
    "optimise_modal_gains",
    "optimise_gains_from_pseudo_open_loop",
    "optimise_gains_per_radial_order",
    "temporal_psd",
    "frozen_flow_modal_psd",
]


def stability_limit(delay: int) -> float:
    """Largest stable integrator gain for a pure delay of ``delay`` frames.

    The characteristic polynomial ``z^d - z^(d-1) + g`` has a root on the unit circle
    ``z = exp(i w)`` when ``g = z^(d-1) (1 - z)`` is real and positive, i.e. at
    ``w = pi / (2 d - 1)`` with ``g = |1 - z| = 2 sin(w / 2)``::

        g_max(d) = 2 sin(pi / (2 (2 d - 1)))     (2, 1, 0.618, 0.445 for d = 1, 2, 3, 4)

    Parameters
    ----------
    delay : int
        Loop delay d >= 1 [frames].

    Returns
    -------
    g_max : float
        The loop is stable for ``0 < g < g_max``.
    """
    if delay < 1:
        raise ValueError(f"delay: must be >= 1 frame, got {delay}")
    return float(2.0 * np.sin(np.pi / (2.0 * (2 * delay - 1))))


def _trapezoid_weights(f: np.ndarray) -> np.ndarray:
    """Weights w with ``w @ y`` the trapezoidal integral of y over the grid ``f``."""
    w = np.zeros_like(f)
    w[1:] += 0.5 * np.diff(f)
    w[:-1] += 0.5 * np.diff(f)
    return w


def _denominator(freq, gain, delay: int, frame_rate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``z^-1``, the gains as (..., 1) and ``1 - z^-1 + g z^-d``, broadcast to (..., n_f)."""
    zi = np.exp(-2j * np.pi * np.asarray(freq, dtype=float) / frame_rate)
    g = np.asarray(gain, dtype=float)[..., None]
    return zi, g, 1.0 - zi + g * zi**delay


def rejection_transfer(freq: np.ndarray, gain: np.ndarray | float, delay: int, frame_rate: float) -> np.ndarray:
    """Rejection transfer ``RTF = (1 - z^-1) / (1 - z^-1 + g z^-d)`` at ``z = exp(2 pi i f / f_s)``.

    Parameters
    ----------
    freq : ndarray, shape (n_f,)  [Hz]
    gain : ndarray or float
        Integrator gain(s); the result broadcasts ``gain[..., None]`` against ``freq``.
    delay : int
        Loop delay [frames].
    frame_rate : float
        Loop frame rate f_s [Hz].

    Returns
    -------
    rtf : complex ndarray, shape np.shape(gain) + (n_f,)
    """
    zi, g, den = _denominator(freq, gain, delay, frame_rate)
    # den = 0 only at f = 0 with g = 0: the open loop passes everything
    return np.divide(1.0 - zi, den, out=np.ones(den.shape, dtype=complex), where=den != 0)


def noise_transfer(freq: np.ndarray, gain: np.ndarray | float, delay: int, frame_rate: float) -> np.ndarray:
    """Noise transfer ``NTF = g z^-d / (1 - z^-1 + g z^-d)`` (measurement noise to residual).

    Same arguments and shape as :func:`rejection_transfer`; ``RTF + NTF = 1``.
    """
    zi, g, den = _denominator(freq, gain, delay, frame_rate)
    return np.divide(g * zi**delay, den, out=np.zeros(den.shape, dtype=complex), where=den != 0)


def ntf_impulse_response(gain: np.ndarray | float, delay: int, n_steps: int) -> np.ndarray:
    """Impulse response h_k of the noise transfer, from ``h_t = h_(t-1) - g h_(t-d) + g delta_(t-d)``.

    Parameters
    ----------
    gain : ndarray or float
        Integrator gain(s).
    delay : int
        Loop delay [frames].
    n_steps : int
        Number of samples.

    Returns
    -------
    h : ndarray, shape np.shape(gain) + (n_steps,)
        ``h[..., k]`` is the residual at frame k for a unit measurement-noise impulse at 0.
    """
    g = np.asarray(gain, dtype=float)
    h = np.zeros(g.shape + (n_steps,))
    for t in range(delay, n_steps):
        h[..., t] = h[..., t - 1] - g * h[..., t - delay] + (g if t == delay else 0.0)
    return h


def noise_propagation(gain: np.ndarray | float, delay: int = 2) -> np.ndarray:
    """Noise propagation ``p(g) = sum_k h_k^2`` of the integrator with delay d.

    Closed forms: ``g / (2 - g)`` (d = 1), ``g (1 + g) / ((1 - g)(2 + g))`` (d = 2), e.g.
    p(0.5) = 0.600, p(0.3) = 0.2422 for d = 2. Other delays: exactly, from the stationary
    covariance of the loop state ``s_t = (u_(t-1), ..., u_(t-d))`` driven by unit white noise
    (discrete Lyapunov equation ``P = A P A^T + B B^T``, ``p = P[d-1, d-1]``). ``inf`` outside
    the stable range ``0 <= g < g_max`` (:func:`stability_limit`).

    Parameters
    ----------
    gain : ndarray or float
        Integrator gain(s).
    delay : int
        Loop delay [frames].

    Returns
    -------
    p : ndarray, shape np.shape(gain)
        Residual variance per unit variance of white measurement noise.
    """
    g = np.asarray(gain, dtype=float)
    stable = (g >= 0) & (g < stability_limit(delay))
    gs = np.where(stable, g, 0.0)
    if delay == 1:
        p = gs / (2.0 - gs)
    elif delay == 2:
        p = gs * (1.0 + gs) / ((1.0 - gs) * (2.0 + gs))
    else:
        flat = gs.ravel()
        p = np.zeros(flat.shape)
        a = np.eye(delay, k=-1)
        a[0, 0] = 1.0
        for k in np.flatnonzero(flat > 0):
            a[0, -1] = -flat[k]
            q = np.zeros((delay, delay))
            q[0, 0] = flat[k] ** 2
            p[k] = solve_discrete_lyapunov(a, q)[-1, -1]
        p = p.reshape(g.shape)
    return np.where(stable, p, np.inf)


def residual_variance(
    gain: np.ndarray,
    freq: np.ndarray,
    psd: np.ndarray,
    noise_variance: np.ndarray | float,
    delay: int = 2,
    frame_rate: float = 1.0,
) -> np.ndarray:
    """Closed-loop residual variance of each mode for each gain.

    ``sigma_res^2(g) = int |RTF(f, g)|^2 PSD(f) df + p(g) sigma_noise^2`` (trapezoidal rule on
    ``freq``).

    Parameters
    ----------
    gain : ndarray, shape (n_gain,)
    freq : ndarray, shape (n_f,)  [Hz], from 0 to ``frame_rate / 2``
    psd : ndarray, shape (n_f, n_mode)  [unit^2 / Hz]
        One-sided temporal PSD of the open-loop modal coefficients.
    noise_variance : ndarray, shape (n_mode,), or float  [unit^2]
        White measurement-noise variance per frame of each coefficient.
    delay : int
        Loop delay [frames].
    frame_rate : float
        Frame rate [Hz]; the default 1 means ``freq`` in cycles per frame.

    Returns
    -------
    variance : ndarray, shape (n_gain, n_mode)  [unit^2]
    """
    g = np.atleast_1d(np.asarray(gain, dtype=float))
    f = np.asarray(freq, dtype=float)
    rtf2 = np.abs(rejection_transfer(f, g, delay, frame_rate)) ** 2
    turbulence = (rtf2 * _trapezoid_weights(f)) @ np.asarray(psd, dtype=float)
    return turbulence + noise_propagation(g, delay)[:, None] * np.asarray(noise_variance, dtype=float)


def optimise_modal_gains(
    freq: np.ndarray,
    psd: np.ndarray,
    noise_variance: np.ndarray | float,
    delay: int = 2,
    frame_rate: float = 1.0,
    n_grid: int = 200,
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal integrator gain of every mode (Gendron & Lena 1994), vectorised over modes.

    The residual variance (:func:`residual_variance`) is evaluated on a grid of ``n_grid``
    gains in ``[0, 0.995 g_max]`` for all modes at once (one (n_gain, n_f) x (n_f, n_mode)
    product), the grid minimum of each mode is refined by the vertex of the parabola through
    it and its two neighbours (clamped to that interval), and the variance is re-evaluated at
    the refined gains. ``g = 0`` (loop open for that mode) is allowed: it wins when the noise
    exceeds what the correction removes.

    Parameters
    ----------
    freq : ndarray, shape (n_f,)  [Hz]
    psd : ndarray, shape (n_f, n_mode)  [unit^2 / Hz]
    noise_variance : ndarray, shape (n_mode,), or float  [unit^2]
    delay : int
        Loop delay [frames].
    frame_rate : float
        Frame rate [Hz]; the default 1 means ``freq`` in cycles per frame.
    n_grid : int
        Number of grid gains.

    Returns
    -------
    gains : ndarray, shape (n_mode,)
    variance : ndarray, shape (n_mode,)  [unit^2]
        Residual variance at the optimal gains.
    """
    psd = np.asarray(psd, dtype=float)
    if psd.ndim == 1:
        psd = psd[:, None]
    n_mode = psd.shape[1]
    noise = np.broadcast_to(np.asarray(noise_variance, dtype=float), (n_mode,))
    grid = np.linspace(0.0, 0.995 * stability_limit(delay), n_grid)
    var = residual_variance(grid, freq, psd, noise, delay, frame_rate)
    i = np.clip(np.argmin(var, axis=0), 1, n_grid - 2)
    modes = np.arange(n_mode)
    v0, v1, v2 = var[i - 1, modes], var[i, modes], var[i + 1, modes]
    step = grid[1] - grid[0]
    curvature = v0 - 2.0 * v1 + v2
    shift = np.zeros(n_mode)
    np.divide(0.5 * (v0 - v2), curvature, out=shift, where=curvature > 0)
    gains = grid[i] + np.clip(shift, -1.0, 1.0) * step
    # a minimum at the grid edge stays there (g = 0, or the top of the grid)
    edge = np.argmin(var, axis=0)
    gains = np.where(edge == 0, grid[0], np.where(edge == n_grid - 1, grid[-1], gains))
    f = np.asarray(freq, dtype=float)
    rtf2 = np.abs(rejection_transfer(f, gains, delay, frame_rate)) ** 2  # (n_mode, n_f)
    best = np.einsum("mf,fm->m", rtf2 * _trapezoid_weights(f), psd) + noise_propagation(gains, delay) * noise
    return gains, best


def optimise_gains_from_pseudo_open_loop(
    freq: np.ndarray,
    psd_pol: np.ndarray,
    delay: int = 2,
    frame_rate: float = 1.0,
    n_grid: int = 200,
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal modal gains from the PSD of *measured* pseudo-open-loop coefficients.

    The pseudo-open-loop coefficient ``c_pol,t = y_t + m_t = phi_t + n_t`` holds the
    measurement noise ``n`` (white, variance ``sigma^2``), so its one-sided PSD is
    ``PSD_phi + 2 sigma^2 / f_s``. Integrated against ``|RTF|^2`` the noise floor gives
    ``sigma^2 sum_k r_k^2 = sigma^2 (1 + p(g))`` (``r = delta - h`` the RTF's impulse response,
    ``h_0 = 0`` for ``d >= 1``; Parseval). Hence::

        int |RTF|^2 PSD_pol df = int |RTF|^2 PSD_phi df + p(g) sigma^2 + sigma^2

    is the Gendron & Lena cost of :func:`residual_variance` plus a constant: minimising it with
    *no* separate noise term counts the noise exactly once, and needs no noise model. Adding
    ``p(g) sigma^2`` to a noisy PSD (the former step iv) counts it twice and gives gains that
    are too low at faint magnitudes (``docs/modal-gains.md``).

    Parameters
    ----------
    freq : ndarray, shape (n_f,)  [Hz]
    psd_pol : ndarray, shape (n_f, n_mode)  [unit^2 / Hz]
        One-sided PSD of the measured pseudo-open-loop coefficients (:func:`temporal_psd`).
    delay, frame_rate, n_grid
        As in :func:`optimise_modal_gains`.

    Returns
    -------
    gains : ndarray, shape (n_mode,)
    variance : ndarray, shape (n_mode,)
        ``int |RTF|^2 PSD_pol df`` at the optimum: the residual variance plus the noise
        variance ``sigma^2`` of a measurement (the residual as the sensor sees it).
    """
    return optimise_modal_gains(freq, psd_pol, 0.0, delay=delay, frame_rate=frame_rate, n_grid=n_grid)


def optimise_gains_per_radial_order(
    freq: np.ndarray,
    psd: np.ndarray,
    radial_order: np.ndarray,
    noise_variance: np.ndarray | float = 0.0,
    delay: int = 2,
    frame_rate: float = 1.0,
    n_grid: int = 200,
) -> tuple[np.ndarray, np.ndarray]:
    """One optimal gain per radial order: the gain minimising the summed residual of its modes.

    The cost is linear in the PSD, so ``sum_(j in n) sigma_res,j^2(g)`` is the cost of
    :func:`optimise_modal_gains` for the summed PSD ``sum_(j in n) PSD_j`` and the summed noise
    variance. The modes of one radial order share the temporal spectrum (cut-off
    ``0.3 (n + 1) V / D``, :func:`frozen_flow_modal_psd`) and nearly the same noise propagation,
    so their optimal gains differ by estimation noise; pooling them divides the variance of the
    estimated cost by about ``n + 1`` and removes the spurious ``g = 0`` of single modes whose
    PSD estimate happened to be noise-like (``docs/modal-gains.md``, "Estimating the PSD").

    Parameters
    ----------
    freq : ndarray, shape (n_f,)  [Hz]
    psd : ndarray, shape (n_f, n_mode)  [unit^2 / Hz]
    radial_order : ndarray of int, shape (n_mode,)
    noise_variance : ndarray, shape (n_mode,), or float  [unit^2]
        0 for a measured pseudo-open-loop PSD (:func:`optimise_gains_from_pseudo_open_loop`).
    delay, frame_rate, n_grid
        As in :func:`optimise_modal_gains`.

    Returns
    -------
    gains : ndarray, shape (n_mode,)
        The gain of each mode's radial order.
    variance : ndarray, shape (n_mode,)  [unit^2]
        The summed residual variance of the mode's order divided by its number of modes.
    """
    psd = np.asarray(psd, dtype=float)
    order = np.asarray(radial_order)
    levels, index = np.unique(order, return_inverse=True)
    member = np.zeros((order.size, levels.size))
    member[np.arange(order.size), index] = 1.0  # (n_mode, n_order)
    noise = np.broadcast_to(np.asarray(noise_variance, dtype=float), (order.size,))
    gains, variance = optimise_modal_gains(freq, psd @ member, noise @ member, delay, frame_rate, n_grid)
    return gains[index], (variance / member.sum(axis=0))[index]


def temporal_psd(
    series: np.ndarray, frame_rate: float, nperseg: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One-sided temporal PSD of modal coefficients from a time series (Welch, Hann window).

    Parameters
    ----------
    series : ndarray, shape (n_frame, n_mode)
        Open-loop (pseudo-open-loop) modal coefficients, one row per frame.
    frame_rate : float
        Sampling rate [Hz].
    nperseg : int, optional
        Segment length (default ``min(n_frame, 256)``); longer resolves lower frequencies.

    Returns
    -------
    freq : ndarray, shape (n_f,)  [Hz], 0 to frame_rate / 2
    psd : ndarray, shape (n_f, n_mode)  [unit^2 / Hz]
        Integrates over ``freq`` to the variance of each (mean-removed) series.
    """
    x = np.asarray(series, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    n = nperseg or min(x.shape[0], 256)
    from scipy.signal import welch  # here: importing scipy.signal costs 0.4-2 s, paid by every loop otherwise

    freq, psd = welch(x, fs=frame_rate, nperseg=n, axis=0, detrend="constant", scaling="density")
    return freq, psd


def frozen_flow_modal_psd(
    freq: np.ndarray,
    variance: np.ndarray,
    radial_order: np.ndarray,
    wind_speed: float,
    diameter: float,
) -> np.ndarray:
    """Asymptotic frozen-flow temporal PSD of modal coefficients (Conan, Rousset & Madec 1995).

    A mode of radial order n has a cut-off ``f_c = 0.3 (n + 1) V / D``; its PSD is flat below
    (``f^(-2/3)`` for tip-tilt, n = 1) and falls as ``f^(-17/3)`` above. Each PSD is normalised
    so that it integrates over ``freq`` to ``variance`` (power above the Nyquist frequency is
    thereby folded into the band, as sampling does).

    Parameters
    ----------
    freq : ndarray, shape (n_f,)  [Hz]
    variance : ndarray, shape (n_mode,)  [unit^2]
        Open-loop variance of each mode.
    radial_order : ndarray, shape (n_mode,)
        Radial order of each mode.
    wind_speed : float
        Effective wind speed V [m/s].
    diameter : float
        Telescope diameter D [m].

    Returns
    -------
    psd : ndarray, shape (n_f, n_mode)  [unit^2 / Hz]
    """
    freq = np.asarray(freq, dtype=float)
    # the tip-tilt f^(-2/3) is integrable; keep f = 0 finite
    f = np.maximum(freq, 1e-6 * max(float(np.max(freq)), 1e-12))[:, None]
    n = np.asarray(radial_order, dtype=float)[None, :]
    fc = 0.3 * (n + 1.0) * wind_speed / diameter
    low = np.where(n == 1, (f / fc) ** (-2.0 / 3.0), 1.0)
    shape = np.where(f < fc, low, (f / fc) ** (-17.0 / 3.0))
    norm = _trapezoid_weights(freq) @ shape
    return shape * (np.asarray(variance, dtype=float) / norm)[None, :]
