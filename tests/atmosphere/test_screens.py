"""Validation of the frozen-flow phase screens and the multi-layer atmosphere.

Statistics are measured on a small grid (64 x 64 pixels of 5 cm, r0 = 10 cm, L0 = 25 m) over
many independent realisations with fixed seeds; the standard errors quoted in the comments are
those measured for these seeds and sizes, so the tolerances are about 3 sigma or more.
"""

from __future__ import annotations

import numpy as np
import pytest

from polypwfs.atmosphere.profiles import Layer, maunakea_profile, mean_wind_speed
from polypwfs.atmosphere.screens import (
    Atmosphere,
    FrozenFlowScreen,
    extrusion_operator,
    fourier_phase_screen,
    lanczos_weights,
)
from polypwfs.atmosphere.turbulence import (
    REFERENCE_WAVELENGTH,
    r0_at_wavelength,
    von_karman_covariance,
    von_karman_structure_function,
)
from polypwfs.config import AtmosphereConfig, LayerConfig, TelescopeConfig

N = 64
PIXEL = 0.05
R0 = 0.10
L0 = 25.0
LAGS = np.array([2, 4, 10, 20, 40])  # 0.1 m ... 2 m
TO_RAD = 2.0 * np.pi / REFERENCE_WAVELENGTH


def structure_function_xy(phase: np.ndarray, lags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Structure function [rad^2] along x (axis 1) and y (axis 0) at integer pixel lags."""
    dx = np.array([np.mean((phase[:, k:] - phase[:, :-k]) ** 2) for k in lags])
    dy = np.array([np.mean((phase[k:] - phase[:-k]) ** 2) for k in lags])
    return dx, dy


def single_layer(seed: int, direction_deg: float = 0.0, L0_: float = L0) -> Atmosphere:
    """One layer (fraction 1) moving at 1 m/s, so that dt [s] = displacement [m]."""
    layers = [Layer(0.0, 1.0, 1.0, direction_deg)]
    return Atmosphere(layers, R0, L0_, N, PIXEL, np.random.default_rng(seed))


def plane_removed(phase: np.ndarray) -> np.ndarray:
    n = phase.shape[0]
    yy, xx = np.mgrid[:n, :n]
    g = np.stack([np.ones(n * n), xx.ravel(), yy.ravel()], axis=1)
    coef, *_ = np.linalg.lstsq(g, phase.ravel(), rcond=None)
    return phase.ravel() - g @ coef


# ---------------------------------------------------------------------------------------------
# one population of 800 independent single-layer atmospheres, measured at t = 0 and after
# translations: static structure function, temporal structure function D_t(s) = D(s) (frozen
# flow), and the correlation with the initial pupil after one and two buffer lengths
TEMPORAL_SHIFTS_M = np.array([0.25, 0.5, 1.0, 2.0])
BUFFER_M = (N + 6) * PIXEL  # 3.5 m
FAR_SHIFTS_M = np.array([BUFFER_M, 2 * BUFFER_M])


@pytest.fixture(scope="module")
def population():
    n_real = 800
    static = np.empty((n_real, 2, LAGS.size))
    temporal = np.empty((n_real, TEMPORAL_SHIFTS_M.size))
    corr = np.empty((n_real, FAR_SHIFTS_M.size))
    for r in range(n_real):
        atm = single_layer(10_000 + r, direction_deg=25.0)
        ph0 = atm.opd() * TO_RAD
        static[r] = structure_function_xy(ph0, LAGS)
        pos = 0.0
        for i, s in enumerate(TEMPORAL_SHIFTS_M):
            atm.advance(s - pos)  # speed 1 m/s: dt [s] = displacement [m]
            pos = s
            temporal[r, i] = np.mean((atm.opd() * TO_RAD - ph0) ** 2)
        p0 = plane_removed(ph0)
        for i, s in enumerate(FAR_SHIFTS_M):
            atm.advance(s - pos)
            pos = s
            p1 = plane_removed(atm.opd() * TO_RAD)
            corr[r, i] = p0 @ p1 / np.sqrt((p0 @ p0) * (p1 @ p1))
    return static, temporal, corr


def _within_three_standard_errors(samples: np.ndarray, theory: np.ndarray) -> np.ndarray:
    """Ratio of the sample mean to theory, asserted within 3 standard errors of 1 (the errors
    measured from the realisations themselves); returns the ratio."""
    ratio = samples.mean(axis=0) / theory
    se = samples.std(axis=0, ddof=1) / np.sqrt(samples.shape[0]) / theory
    assert np.all(np.abs(ratio - 1.0) < 3 * se), (ratio, se)
    return ratio


def test_static_structure_function(population):
    """D(r) at t = 0 over 0.1-2 m against von Karman, within 3 standard errors of the 800
    realisations at every lag: the isotropic average of x and y (measured 1.000-1.007, s.e.
    0.008 at 0.1 m to 0.025 at 2 m, so 2.4% to 7.5% at 3 s.e.) and each axis."""
    static, _, _ = population
    theory = von_karman_structure_function(LAGS * PIXEL, R0, L0)
    _within_three_standard_errors(static.mean(axis=1), theory)
    _within_three_standard_errors(static[:, 0], theory)
    _within_three_standard_errors(static[:, 1], theory)


def test_fourier_screen_structure_function():
    theory = von_karman_structure_function(LAGS * PIXEL, R0, L0)
    rng = np.random.default_rng(3)
    n_real = 600
    samples = np.array([structure_function_xy(fourier_phase_screen(2 * N, PIXEL, R0, L0, rng)[:N, :N], LAGS)
                        for _ in range(n_real)])  # (n_real, 2, n_lag)
    # the FFT screen has no power beyond Nyquist: 2-3% low at 2 pixels (extrusion is exact there),
    # a bias larger than its s.e. there; from 4 pixels on, within 3 standard errors
    ratio = samples.mean(axis=0) / theory
    assert np.all((ratio[:, 0] < 1.0) & (ratio[:, 0] > 0.95))
    _within_three_standard_errors(samples[:, :, 1:], theory[1:])


def test_temporal_structure_function_is_spatial_one(population):
    """Frozen flow: <(phi(x, t) - phi(x, 0))^2> = D(v t), including sub-pixel positions."""
    _, temporal, _ = population
    # within 3 standard errors at every shift (measured 1.00-1.01, s.e. 0.009-0.022)
    _within_three_standard_errors(temporal, von_karman_structure_function(TEMPORAL_SHIFTS_M, R0, L0))


def test_no_wraparound(population):
    """After one and two buffer lengths the pupil is a new one: plane-removed correlation ~ 0.

    A periodic (wrapped) screen of the buffer size would give a correlation of 1 at 3.5 m.
    Von Karman theory gives a small negative value at one pupil-and-a-bit (a 51 m FFT screen
    gives about -0.07 at 3.5 m and +0.01 at 7 m; measured here -0.029 and -0.011, s.e. 0.01).
    """
    _, _, corr = population
    mean = corr.mean(axis=0)
    assert np.all(np.abs(mean) < 0.1), mean


@pytest.mark.parametrize("direction_deg", [0.0, 90.0, 33.7])
def test_translated_structure_function(direction_deg):
    """After long translations (6.7 m between snapshots, 100 snapshots per realisation, i.e.
    672 m and > 13,000 extrusions, 10 realisations) with sub-pixel offsets, D(r) is still von
    Karman along x and y, for motion along x, along y and oblique."""
    theory = von_karman_structure_function(LAGS * PIXEL, R0, L0)
    samples = []
    for r in range(10):
        atm = single_layer(20_000 + r, direction_deg)
        for _ in range(100):
            atm.advance(134.37 * PIXEL)
            samples.append(structure_function_xy(atm.opd() * TO_RAD, LAGS))
        assert sum(s.n_extrusions for s in atm.screens) > 13_000
    # snapshots 6.7 m apart share no turbulence (the pupil is 3.2 m): 1000 independent samples,
    # within 3 standard errors at every lag
    _within_three_standard_errors(np.array(samples), theory)


def test_power_law_slope():
    """For a large outer scale, D(r) ~ r^(5/3) at small r: log-log slope over 0.1-0.5 m."""
    lags = np.array([2, 3, 4, 6, 8, 10])
    big_l0 = 1e6
    acc = np.zeros(lags.size)
    n_real = 200
    for r in range(n_real):
        atm = single_layer(30_000 + r, direction_deg=60.0, L0_=big_l0)
        atm.advance(37.3 * PIXEL)  # sub-pixel position, after extrusions
        dx, dy = structure_function_xy(atm.opd() * TO_RAD, lags)
        acc += 0.5 * (dx + dy)
    slope = np.polyfit(np.log(lags * PIXEL), np.log(acc / n_real), 1)[0]
    theory = von_karman_structure_function(lags * PIXEL, R0, big_l0)
    theory_slope = np.polyfit(np.log(lags * PIXEL), np.log(theory), 1)[0]
    assert abs(theory_slope - 5.0 / 3.0) < 0.005
    assert abs(slope - 5.0 / 3.0) < 0.03, slope


def test_multilayer_sum_has_configured_r0():
    """Seven Maunakea layers at the full r0 each, weighted sqrt(f_l): the sum has r0.

    r0 fitted from the geometric mean of D_measured / D_vonKarman(r0) over 0.1-1 m (40
    atmospheres x 3 snapshots 0.5 s apart; measured r0 = 0.1025 m, s.e. ~1.5%).
    """
    lags = LAGS[:4]
    theory = von_karman_structure_function(lags * PIXEL, R0, L0)
    acc = np.zeros(lags.size)
    count = 0
    for r in range(40):
        atm = Atmosphere(maunakea_profile(), R0, L0, N, PIXEL, np.random.default_rng(40_000 + r))
        for _ in range(3):
            atm.advance(0.5)
            dx, dy = structure_function_xy(atm.opd() * TO_RAD, lags)
            acc += 0.5 * (dx + dy)
            count += 1
    ratio = acc / count / theory
    r0_fit = R0 * np.exp(np.mean(np.log(ratio))) ** (-3.0 / 5.0)  # D ~ r0^(-5/3)
    assert abs(r0_fit / R0 - 1.0) < 0.05, r0_fit


def test_r0_wavelength_scaling_of_the_opd():
    """The OPD is achromatic, so the phase at lambda has the von Karman D of
    r0(lambda) = r0 (lambda / 500 nm)^(6/5): fit r0 at 500 nm and 1650 nm from the same screens."""
    lags = np.array([2, 4, 8])
    acc = np.zeros(lags.size)
    n_real = 200
    for r in range(n_real):
        atm = single_layer(50_000 + r)
        acc += np.mean(structure_function_xy(atm.opd(), lags), axis=0)  # OPD structure function [m^2]
    d_opd = acc / n_real
    fits = {}
    for lam in (500e-9, 1650e-9):
        d_phase = d_opd * (2 * np.pi / lam) ** 2
        unit = von_karman_structure_function(lags * PIXEL, 1.0, L0)  # D for r0 = 1 m
        fits[lam] = np.mean(d_phase / unit) ** (-3.0 / 5.0)
    assert abs(fits[500e-9] / R0 - 1.0) < 0.03
    assert abs(fits[1650e-9] / r0_at_wavelength(R0, 1650e-9) - 1.0) < 0.03
    assert fits[1650e-9] / fits[500e-9] == pytest.approx(3.3**1.2, rel=1e-9)


@pytest.mark.parametrize(
    "direction_deg, axis, sign", [(0.0, 1, 1), (90.0, 0, 1), (180.0, 1, -1), (270.0, 0, -1)]
)
def test_integer_translation_is_exact(direction_deg, axis, sign):
    """A translation by an integer number of pixels (binary-exact numbers) shifts the OPD
    exactly, bit for bit, across extrusions: phi_new(x) = phi_old(x - k)."""
    pixel = 1.0 / 16.0
    atm = Atmosphere([Layer(0.0, 1.0, 8.0, direction_deg)], 0.1, L0, 32, pixel, np.random.default_rng(1))
    before = atm.opd()
    k = 5
    for _ in range(k):
        atm.advance(1.0 / 128.0)  # 8 m/s * 1/128 s = 1/16 m = 1 pixel
    after = atm.opd()
    assert atm.screens[0].n_extrusions >= k - 1
    if sign < 0:
        before, after = np.flip(before, axis), np.flip(after, axis)
    if axis == 1:
        np.testing.assert_array_equal(after[:, k:], before[:, :-k])
    else:
        np.testing.assert_array_equal(after[k:], before[:-k])
    assert not np.allclose(after, before)


def test_oblique_integer_translation():
    """Oblique (45 deg) motion by (3, 3) pixels: equal to the shifted OPD to rounding."""
    atm = Atmosphere([Layer(0.0, 1.0, 1.0, 45.0)], 0.1, L0, 32, PIXEL, np.random.default_rng(2))
    before = atm.opd()
    atm.advance(3 * PIXEL * np.sqrt(2.0))
    after = atm.opd()
    np.testing.assert_allclose(after[3:, 3:], before[:-3, :-3], rtol=0, atol=1e-9 * np.std(before))


def test_subpixel_translation_preserves_psd():
    """Half-pixel translation (worst case of the kernel): the x-PSD is kept within 2% up to the
    DM cut-off of 4 pixels per actuator (0.125 cycles/pixel) and follows the Lanczos-3 transfer
    |H(f)|^2 (within 1.5%) up to 0.3 cycles/pixel; the variance is unchanged to 0.5%."""
    n_real = 200
    win = np.hanning(N)
    p0 = np.zeros(N // 2 + 1)
    p1 = np.zeros(N // 2 + 1)
    var0 = var1 = 0.0
    for r in range(n_real):
        atm = single_layer(60_000 + r)
        a = atm.opd() * TO_RAD
        atm.advance(0.5 * PIXEL)  # 0.5 pixel along +x, no extrusion
        b = atm.opd() * TO_RAD
        # compare the same interior columns (the field moved by half a pixel)
        p0 += np.mean(np.abs(np.fft.rfft((a - a.mean(1, keepdims=True)) * win, axis=1)) ** 2, axis=0)
        p1 += np.mean(np.abs(np.fft.rfft((b - b.mean(1, keepdims=True)) * win, axis=1)) ** 2, axis=0)
        var0 += np.var(a[:, 8:-8])
        var1 += np.var(b[:, 8:-8])
    f = np.fft.rfftfreq(N)
    ratio = p1 / p0
    w = lanczos_weights(0.5)
    k = np.arange(-2, 4)
    h2 = np.abs(np.exp(2j * np.pi * f[:, None] * (k - 0.5)) @ w) ** 2
    low = (f > 0) & (f <= 0.125)
    mid = (f > 0) & (f <= 0.3)
    np.testing.assert_allclose(ratio[low], 1.0, atol=0.02)
    np.testing.assert_allclose(ratio[mid], h2[mid], rtol=0.015)
    assert var1 / var0 == pytest.approx(1.0, abs=0.005)


def test_extrusion_operator_solves_the_conditional_mean():
    """A C_zz = C_xz to 1e-12 (relative) for L0 = 25 m and for L0 = 1e6 m (near Kolmogorov,
    where C_zz has condition number ~1e12), and the conditional variance is the same."""
    m = 40
    cond_var = {}
    for outer in (25.0, 1e6):
        op = extrusion_operator(m, PIXEL, outer)
        py = np.concatenate([np.full(m, -1.0), op.rows]) * PIXEL
        px = np.concatenate([np.arange(m), op.cols]) * PIXEL
        r = np.hypot(py[:, None] - py[None, :], px[:, None] - px[None, :])
        b0 = von_karman_covariance(np.zeros(1), 1.0, outer)[0]
        c = b0 - 0.5 * von_karman_structure_function(r, 1.0, outer)
        residual = op.A @ c[m:, m:] - c[:m, m:]
        assert np.abs(residual).max() < 1e-12 * np.abs(c[:m, m:]).max()
        cond_var[outer] = np.diag(op.B @ op.B.T)
    # piston-free quantity: almost independent of L0 at 5 cm (D differs by < 3% at that scale)
    np.testing.assert_allclose(cond_var[1e6], cond_var[25.0], rtol=0.03)


def test_opd_units_and_layer_weights():
    """OPD [m] = sqrt(f) phi * 500 nm / 2 pi: a 2-layer atmosphere equals the weighted sum of its
    two layers, and r0 rescales the OPD by r0^(-5/6)."""
    layers = [Layer(0.0, 0.3, 5.0, 10.0), Layer(8000.0, 0.7, 15.0, 200.0)]
    atm = Atmosphere(layers, 0.15, L0, 32, PIXEL, np.random.default_rng(4))
    atm.advance(0.0137)
    total = atm.opd()
    expected = sum(
        np.sqrt(layer.fraction) * screen.phase(0.15) * REFERENCE_WAVELENGTH / (2 * np.pi)
        for layer, screen in zip(layers, atm.screens)
    )
    np.testing.assert_allclose(total, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    atm.r0 = 0.075
    np.testing.assert_allclose(atm.opd(), total * 2 ** (5.0 / 6.0), rtol=1e-12)
    out32 = np.empty((32, 32), np.float32)
    assert atm.opd(out32) is out32
    np.testing.assert_allclose(out32, total * 2 ** (5.0 / 6.0), rtol=1e-6)


def test_reproducible_from_seed():
    a = Atmosphere(maunakea_profile(), 0.16, L0, 32, PIXEL, np.random.default_rng(7))
    b = Atmosphere(maunakea_profile(), 0.16, L0, 32, PIXEL, np.random.default_rng(7))
    for _ in range(20):
        a.advance(0.002)
        b.advance(0.002)
    np.testing.assert_array_equal(a.opd(), b.opd())
    c = Atmosphere(maunakea_profile(), 0.16, L0, 32, PIXEL, np.random.default_rng(8))
    assert np.corrcoef(a.opd().ravel(), c.opd().ravel())[0, 1] < 0.9


def test_from_config_rescales_wind_to_the_paper_mean():
    atm_cfg = AtmosphereConfig(r0=0.08, L0=25.0, profile="maunakea", mean_wind_speed=11.0)
    tel = TelescopeConfig(diameter=10.0, resolution=40)
    atm = Atmosphere.from_config(atm_cfg, tel, np.random.default_rng(0))
    assert mean_wind_speed(atm.layers) == pytest.approx(11.0, rel=1e-12)
    assert mean_wind_speed(maunakea_profile()) == pytest.approx(8.6206, abs=1e-4)
    assert atm.layers[5].wind_speed_m_s == pytest.approx(19.06 * 11.0 / 8.620558, rel=1e-5)
    assert (atm.r0, atm.L0, atm.n_pixels, atm.pixel_scale) == (0.08, 25.0, 40, 0.25)
    assert atm.opd().shape == (40, 40)


def test_from_config_single_and_custom():
    tel = TelescopeConfig(diameter=8.0, resolution=32)
    single = Atmosphere.from_config(
        AtmosphereConfig(
            profile="single", single_layer_wind_speed=12.0, single_layer_wind_direction="90 deg"
        ),
        tel,
        np.random.default_rng(0),
    )
    vx, vy = single.layers[0].velocity_m_s
    assert (abs(vx), vy) == (pytest.approx(0.0, abs=1e-12), pytest.approx(12.0))
    custom = Atmosphere.from_config(
        AtmosphereConfig(
            profile="custom",
            layers=(
                LayerConfig(altitude="1 km", fraction=0.6, wind_speed=5.0, wind_direction=0.0),
                LayerConfig(altitude="10 km", fraction=0.4, wind_speed=20.0, wind_direction=45.0),
            ),
        ),
        tel,
        np.random.default_rng(0),
    )
    assert [layer.altitude_m for layer in custom.layers] == [1000.0, 10000.0]
    assert mean_wind_speed(custom.layers) == pytest.approx(0.6 * 5 + 0.4 * 20)


def test_frozen_flow_screen_moves_with_the_wind():
    """FrozenFlowScreen.translate(+1 px, 0) shifts the pattern towards +x (phi(x - d))."""
    screen = FrozenFlowScreen(16, PIXEL, L0, np.random.default_rng(5))
    a = screen.phase()
    screen.translate(1.0, 0.0)
    np.testing.assert_array_equal(screen.phase()[:, 1:], a[:, :-1])


def test_invalid_arguments():
    with pytest.raises(ValueError, match="r0"):
        Atmosphere(maunakea_profile(), -0.1, L0, 16, PIXEL, np.random.default_rng(0))
    with pytest.raises(ValueError, match="layers"):
        Atmosphere([], 0.1, L0, 16, PIXEL, np.random.default_rng(0))
    with pytest.raises(ValueError, match="fraction"):
        Layer(0.0, 0.0, 1.0)
