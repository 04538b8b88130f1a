"""Modal gain optimisation: noise propagation p(g), stability limit, optimal gains (control/gains.py)."""

from __future__ import annotations

import numpy as np
import pytest

from polypwfs.control.gains import (
    frozen_flow_modal_psd,
    noise_propagation,
    noise_transfer,
    ntf_impulse_response,
    optimise_gains_from_pseudo_open_loop,
    optimise_gains_per_radial_order,
    optimise_modal_gains,
    rejection_transfer,
    residual_variance,
    stability_limit,
    temporal_psd,
)

FRAME_RATE = 500.0


def simulate_loop(phi: np.ndarray, noise: np.ndarray, gains: np.ndarray, delay: int) -> np.ndarray:
    """Time-domain integrator with a pure delay, one column per gain (independent of gains.py).

    e_t = phi_t - u_(t-d);  u_t = u_(t-1) + g (e_t + n_t).  Returns the residuals (T, n_gain).
    """
    t_len = phi.shape[0]
    u = np.zeros((t_len + delay, gains.size))  # u[t + delay] is the command computed at frame t
    res = np.empty((t_len, gains.size))
    for t in range(t_len):
        res[t] = phi[t] - u[t]
        u[t + delay] = u[t + delay - 1] + gains * (res[t] + noise[t])
    return res


def ar1_series(rng: np.random.Generator, n: int, a: float, variance: float) -> np.ndarray:
    x = np.empty(n)
    w = rng.standard_normal(n) * np.sqrt(variance * (1 - a * a))
    x[0] = rng.standard_normal() * np.sqrt(variance)
    for t in range(1, n):
        x[t] = a * x[t - 1] + w[t]
    return x


def ar1_psd(freq: np.ndarray, a: float, variance: float) -> np.ndarray:
    """One-sided PSD [unit^2/Hz] of the AR(1) sequence x_t = a x_(t-1) + w_t sampled at FRAME_RATE."""
    return 2 * variance * (1 - a * a) / (FRAME_RATE * np.abs(1 - a * np.exp(-2j * np.pi * freq / FRAME_RATE)) ** 2)


def test_noise_propagation_check_values():
    # physics_checks.md: 2-frame delay p(0.5) = 0.600, p(0.3) = 0.2422; 1-frame delay g / (2 - g)
    assert noise_propagation(0.5, 2) == pytest.approx(0.600, abs=5e-4)
    assert noise_propagation(0.3, 2) == pytest.approx(0.2422, abs=5e-5)
    g = np.array([0.1, 0.5, 1.0, 1.5])
    np.testing.assert_allclose(noise_propagation(g, 1), g / (2 - g), rtol=1e-14)
    assert noise_propagation(0.0, 2) == 0.0
    assert np.isinf(noise_propagation(1.0, 2)) and np.isinf(noise_propagation(-0.1, 2))


@pytest.mark.parametrize("delay", [1, 2, 3, 4])
def test_noise_propagation_equals_impulse_response_sum(delay):
    g_max = stability_limit(delay)
    g = np.linspace(0.05, 0.9, 12) * g_max
    h = ntf_impulse_response(g, delay, 6000)
    np.testing.assert_allclose(noise_propagation(g, delay), np.sum(h**2, axis=-1), rtol=1e-9)


@pytest.mark.parametrize("delay, gains", [(1, [0.3, 1.0, 1.6]), (2, [0.2, 0.5, 0.8])])
def test_noise_propagation_time_domain(delay, gains):
    rng = np.random.default_rng(11)
    gains = np.array(gains)
    noise = rng.standard_normal(120_000)
    res = simulate_loop(np.zeros(noise.size), noise, gains, delay)
    measured = res[2000:].var(axis=0)
    # residual samples are correlated; 3% covers the estimator scatter at these gains
    np.testing.assert_allclose(measured, noise_propagation(gains, delay), rtol=0.03)


@pytest.mark.parametrize("delay, expected", [(1, 2.0), (2, 1.0), (3, 0.6180339887), (4, 0.4450418679)])
def test_stability_limit(delay, expected):
    g_max = stability_limit(delay)
    assert g_max == pytest.approx(expected, rel=1e-9)

    def max_root(g):
        return np.max(np.abs(np.roots(np.r_[1.0, -1.0, np.zeros(delay - 1)] + np.r_[np.zeros(delay), g])))

    assert max_root(0.99 * g_max) < 1.0 < max_root(1.01 * g_max)


def test_transfer_functions():
    f = np.linspace(0, FRAME_RATE / 2, 101)
    g = np.array([0.0, 0.3, 0.7])
    rtf = rejection_transfer(f, g, 2, FRAME_RATE)
    ntf = noise_transfer(f, g, 2, FRAME_RATE)
    assert rtf.shape == (3, 101)
    np.testing.assert_allclose(rtf + ntf, 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(rtf[0]), 1.0)  # open loop
    assert abs(rtf[1, 0]) == 0.0  # an integrator rejects the static error
    # Parseval: the mean of |NTF|^2 over [0, f_s/2] is p(g)
    f_fine = np.linspace(0, FRAME_RATE / 2, 200_001)
    p = np.trapezoid(np.abs(noise_transfer(f_fine, 0.5, 2, FRAME_RATE)) ** 2, f_fine) / (FRAME_RATE / 2)
    assert p == pytest.approx(0.6, rel=1e-6)


def test_optimal_gain_decreases_with_noise():
    f = np.linspace(0, FRAME_RATE / 2, 2001)
    psd = np.repeat(ar1_psd(f, 0.99, 1.0)[:, None], 6, axis=1)
    noise = np.array([1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0])
    gains, var = optimise_modal_gains(f, psd, noise, delay=2, frame_rate=FRAME_RATE)
    assert np.all(np.diff(gains) < 0)
    assert gains[0] == pytest.approx(0.45, abs=0.02)
    assert 0 <= gains[-1] < 0.05
    assert np.all(var <= 1.0 + 1e-9)  # never worse than the open loop (g = 0 is on the grid)
    # the optimum of each mode is the minimum of its residual-variance curve
    g_fine = np.linspace(0, 0.99, 991)
    curve = residual_variance(g_fine, f, psd, noise, 2, FRAME_RATE)
    np.testing.assert_allclose(var, curve.min(axis=0), rtol=1e-4)
    np.testing.assert_allclose(gains, g_fine[np.argmin(curve, axis=0)], atol=2e-3)


def test_optimal_gain_matches_time_domain_grid_search():
    rng = np.random.default_rng(5)
    a, noise_var, n = 0.99, 0.05, 80_000
    phi = ar1_series(rng, n, a, 1.0)
    noise = rng.standard_normal(n) * np.sqrt(noise_var)
    grid = np.linspace(0.02, 0.9, 45)
    simulated = simulate_loop(phi, noise, grid, 2)[2000:].var(axis=0)  # common random numbers
    g_sim = grid[np.argmin(simulated)]

    f = np.linspace(0, FRAME_RATE / 2, 4001)
    g_opt, v_opt = optimise_modal_gains(f, ar1_psd(f, a, 1.0)[:, None], noise_var, 2, FRAME_RATE)
    assert g_opt[0] == pytest.approx(0.318, abs=0.005)
    assert abs(g_opt[0] - g_sim) <= 0.03
    assert v_opt[0] == pytest.approx(simulated.min(), rel=0.03)
    model = residual_variance(grid, f, ar1_psd(f, a, 1.0)[:, None], noise_var, 2, FRAME_RATE)[:, 0]
    # below g ~ 0.1 the residual is the slow turbulence itself, whose sample variance scatters more
    np.testing.assert_allclose(simulated[grid >= 0.1], model[grid >= 0.1], rtol=0.03)

    # the same optimum from a Welch PSD of the open-loop telemetry
    f_w, psd_w = temporal_psd(phi, FRAME_RATE, nperseg=2048)
    g_w, _ = optimise_modal_gains(f_w, psd_w, noise_var, 2, FRAME_RATE)
    assert abs(g_w[0] - g_opt[0]) < 0.03


def test_temporal_psd_integrates_to_variance():
    rng = np.random.default_rng(2)
    x = np.stack([ar1_series(rng, 40_000, a, v) for a, v in ((0.9, 1.0), (0.5, 4.0))], axis=1)
    f, psd = temporal_psd(x, FRAME_RATE, nperseg=1024)
    assert psd.shape == (513, 2) and f[-1] == FRAME_RATE / 2
    np.testing.assert_allclose(np.trapezoid(psd, f, axis=0), x.var(axis=0), rtol=0.02)


def test_frozen_flow_psd():
    f = np.linspace(0, FRAME_RATE / 2, 5001)
    var = np.array([2.0, 1.0, 0.1])
    psd = frozen_flow_modal_psd(f, var, np.array([1, 2, 10]), wind_speed=10.0, diameter=10.0)
    np.testing.assert_allclose(np.trapezoid(psd, f, axis=0), var, rtol=1e-10)
    fc = 0.3 * 11 * 10 / 10  # cut-off of order 10 [Hz]
    i1, i2 = np.searchsorted(f, [2 * fc, 4 * fc])
    slope = np.log(psd[i2, 2] / psd[i1, 2]) / np.log(f[i2] / f[i1])
    assert slope == pytest.approx(-17 / 3, abs=0.01)
    # higher orders are faster: the high-order mode keeps more of its power at high frequency
    assert psd[i2, 2] / var[2] > psd[i2, 1] / var[1]


def test_noise_counted_once_from_a_measured_pseudo_open_loop():
    """Step iv (docs/modal-gains.md): the pseudo-open-loop telemetry phi + n of a noisy loop
    already holds the noise; optimising on its PSD without a separate noise term gives the
    true Gendron & Lena optimum, adding p(g) sigma^2 again gives a gain that is too low."""
    rng = np.random.default_rng(11)
    a, noise_var, n = 0.99, 0.05, 80_000
    phi = ar1_series(rng, n, a, 1.0)
    noise = rng.standard_normal(n) * np.sqrt(noise_var)
    f = np.linspace(0, FRAME_RATE / 2, 4001)
    g_true, v_true = optimise_modal_gains(f, ar1_psd(f, a, 1.0)[:, None], noise_var, 2, FRAME_RATE)
    # Parseval: the white floor 2 sigma^2 / f_s through |RTF|^2 integrates to sigma^2 (1 + p(g))
    grid = np.array([0.1, 0.3, 0.6])
    floor = np.full((f.size, 1), 2 * noise_var / FRAME_RATE)
    np.testing.assert_allclose(
        residual_variance(grid, f, floor, 0.0, 2, FRAME_RATE)[:, 0], noise_var * (1 + noise_propagation(grid, 2)), rtol=1e-3
    )
    # the measured pseudo-open loop of a closed loop at some gain: u_(t-d) + y_t = phi_t + n_t
    pol = phi + noise
    f_w, psd_w = temporal_psd(pol, FRAME_RATE, nperseg=2048)
    g_once, _ = optimise_gains_from_pseudo_open_loop(f_w, psd_w, 2, FRAME_RATE)
    g_twice, _ = optimise_modal_gains(f_w, psd_w, noise_var, 2, FRAME_RATE)
    assert abs(g_once[0] - g_true[0]) < 0.03  # g_true = 0.318 (test above)
    assert g_twice[0] < g_true[0] - 0.05
    # and in the time domain the once-counted gain gives the lower residual
    sim = simulate_loop(phi, noise, np.array([g_once[0], g_twice[0]]), 2)[2000:].var(axis=0)
    assert sim[0] < sim[1]
    assert sim[0] == pytest.approx(v_true[0], rel=0.03)


def test_gains_per_radial_order_pool_the_modes_of_an_order():
    """Step iv from a short buffer (docs/modal-gains.md, "Estimating the PSD"): one gain per
    radial order minimises the summed cost of its modes exactly, and from 200-frame
    pseudo-open-loop buffers of modes that share one spectrum (AR(1), a = 0.99, sigma_n^2 = 0.05:
    optimum 0.318, test above) it scatters less around the optimum than per-mode gains, with no
    spurious g = 0."""
    f = np.linspace(0, FRAME_RATE / 2, 1001)
    order = np.array([1, 1, 2, 2, 2, 3, 3, 3, 3])
    scale = np.array([4.0, 3.0, 1.0, 0.8, 1.2, 0.2, 0.3, 0.25, 0.1])
    psd = ar1_psd(f, 0.99, 1.0)[:, None] * scale
    noise = np.array([0.05, 0.05, 0.05, 0.05, 0.05, 0.1, 0.1, 0.1, 0.1])
    g, v = optimise_gains_per_radial_order(f, psd, order, noise, 2, FRAME_RATE)
    grid = np.linspace(0, 0.99, 991)
    cost = residual_variance(grid, f, psd, noise, 2, FRAME_RATE)
    for n in (1, 2, 3):
        k = order == n
        assert np.all(g[k] == g[k][0])
        summed = cost[:, k].sum(axis=1)
        assert abs(g[k][0] - grid[np.argmin(summed)]) < 2e-3
        assert v[k][0] == pytest.approx(summed.min() / k.sum(), rel=1e-4)
    # estimation: 400 buffers of 200 frames, 4 modes of one order with the same spectrum
    rng = np.random.default_rng(5)
    per_mode, pooled = [], []
    for _ in range(400):
        x = np.stack([ar1_series(rng, 200, 0.99, 1.0) for _ in range(4)], axis=1) + rng.standard_normal((200, 4)) * np.sqrt(0.05)
        fw, pw = temporal_psd(x, FRAME_RATE, nperseg=100)
        per_mode.append(optimise_gains_from_pseudo_open_loop(fw, pw, 2, FRAME_RATE)[0])
        pooled.append(optimise_gains_per_radial_order(fw, pw, np.full(4, 2), 0.0, 2, FRAME_RATE)[0])
    per_mode, pooled = np.array(per_mode), np.array(pooled)
    assert np.sqrt(np.mean((pooled - 0.318) ** 2)) < 0.7 * np.sqrt(np.mean((per_mode - 0.318) ** 2))
    assert pooled.min() > 0.1
