"""MKID detector model: response matrix, dead time, pile-up, dark/hot/dead pixels, count-rate cap,
and the agreement of frame mode with event mode (binned photon lists)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from polypwfs.config import DetectorConfig
from polypwfs.spectral.bands import DEFAULT_LAMBDA0_M, Band, resolve_bands
from polypwfs.spectral.cases import colour_case
from polypwfs.wfs.mkid import (
    DETECTOR_PRESETS,
    H_C,
    CountRateWarning,
    IdealDetector,
    MKIDArray,
    build_detector,
    dead_time_rate,
    pile_up_probability,
    resolving_power,
)
from polypwfs.wfs.photons import PhotonList, bin_photons

ZYJH = resolve_bands(["Z", "Y", "J", "H"])


def nm(x: float) -> float:
    return x * 1e-9


def _phi(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def _uniform(n_wavelength: int, shape=(1, 1)) -> np.ndarray:
    return np.full((n_wavelength,) + shape, 1.0 / (shape[0] * shape[1]))


# ------------------------------------------------------------------- resolution and response
def test_resolving_power_law():
    assert resolving_power(400e-9, 19, 400e-9, 1.0) == pytest.approx(19)
    assert resolving_power(800e-9, 19, 400e-9, 1.0) == pytest.approx(9.5)
    assert resolving_power(800e-9, 19, 400e-9, 0.5) == pytest.approx(19 / math.sqrt(2))


def test_response_matrix_is_gaussian_band_probability():
    # Y band 970-1070 nm, photons at 1000 nm, R0 = 19 at 400 nm, alpha = 1 (constant FWHM_E)
    y = Band("Y", nm(970), nm(1070), nm(1020))
    det = MKIDArray([y], np.array([nm(1000)]), (1, 1), quantum_efficiency=0.3,
                    energy_resolution=19, resolution_wavelength=nm(400), resolution_exponent=1.0)
    e = H_C / nm(1000)
    sigma = (H_C / nm(400)) / 19 / (2 * math.sqrt(2 * math.log(2)))
    p = _phi((H_C / nm(970) - e) / sigma) - _phi((H_C / nm(1070) - e) / sigma)
    assert p == pytest.approx(0.5892, abs=2e-4)  # hand value
    assert det.response_matrix[0, 0] == pytest.approx(0.3 * p, rel=1e-9)
    assert det.out_of_band_probability[0] == pytest.approx(0.3 * (1 - p), rel=1e-9)


def test_response_columns_plus_out_of_band_equal_qe():
    wl = np.linspace(nm(800), nm(1800), 17)
    det = MKIDArray(ZYJH, wl, (1, 1), quantum_efficiency=lambda w: 0.2 + 0.1 * (w > nm(1200)))
    total = det.response_matrix.sum(0) + det.out_of_band_probability
    np.testing.assert_allclose(total, det.qe, rtol=1e-12)
    assert det.qe[0] == pytest.approx(0.2) and det.qe[-1] == pytest.approx(0.3)


def test_photon_at_shared_edge_splits_equally():
    a, b = Band("A", nm(900), nm(1000), nm(950)), Band("B", nm(1000), nm(1100), nm(1050))
    det = MKIDArray([a, b], np.array([nm(1000)]), (1, 1), quantum_efficiency=1.0, energy_resolution=300)
    np.testing.assert_allclose(det.response_matrix[:, 0], [0.5, 0.5], atol=1e-9)


def test_case1_bands_one_fwhm_wide_leak_into_their_neighbours():
    """Case 1 (R0 = 19 at 410 nm): each band is one FWHM wide, so a photon at a band centre stays
    in it with probability ~ erf(sqrt(ln 2)) = 0.76 and leaks ~12% into each neighbour."""
    bands = colour_case(1)
    wl = np.array([b.centre_m for b in bands])
    mec = MKIDArray(bands, wl, (1, 1), quantum_efficiency=1.0, energy_resolution=19)
    diagonal = np.diag(mec.response_matrix)
    assert math.erf(math.sqrt(math.log(2))) == pytest.approx(0.7610, abs=1e-4)
    assert np.all((diagonal > 0.66) & (diagonal < 0.77)), diagonal
    neighbours = np.concatenate([np.diag(mec.response_matrix, 1), np.diag(mec.response_matrix, -1)])
    assert np.all((neighbours > 0.12) & (neighbours < 0.19)), neighbours
    assert resolving_power(wl[-1], 19, DEFAULT_LAMBDA0_M, 1.0) == pytest.approx(4.87, abs=0.01)
    elt = MKIDArray(bands, wl, (1, 1), quantum_efficiency=1.0, energy_resolution=50)
    assert np.all(np.diag(elt.response_matrix) > 0.98)


# ------------------------------------------------------------------- dead time and pile-up
def test_expected_counts_follow_non_paralysable_dead_time():
    wide = Band("all", nm(500), nm(3000), nm(1000))
    det = MKIDArray([wide], np.array([nm(1000)]), (1, 1), quantum_efficiency=1.0, energy_resolution=200,
                    dark_rate=0.0, dead_time=10e-6, pile_up_window=0.0, max_count_rate=None)
    n, T = 1e5, 0.01
    mean = det.expected_frame(_uniform(1), np.array([n]), T)
    assert mean.sum() == pytest.approx(T * n / (1 + n * 10e-6), rel=1e-9)  # half the photons
    assert dead_time_rate(n, 10e-6) == pytest.approx(5e4)


def _pile_up_detector(extra_bands=()):
    # 1600 nm photons: pairs are measured at 800 nm, triples at 533 nm
    bands = [*extra_bands, Band("pair", nm(700), nm(900), nm(800)), Band("single", nm(1300), nm(2000), nm(1600))]
    return MKIDArray(bands, np.array([nm(1600)]), (1, 1), quantum_efficiency=1.0, energy_resolution=200,
                     dark_rate=0.0, dead_time=10e-6, pile_up_window=1e-6, max_count_rate=None)


def test_pile_up_merges_pairs_into_double_energy():
    det = _pile_up_detector()
    n, T = 1e5, 0.01
    mu = n * 1e-6
    mean = det.expected_frame(_uniform(1), np.array([n]), T, out_of_band=True)[:, 0, 0]
    events = T * n / (1 + n * 1e-5)
    assert mean.sum() == pytest.approx(events, rel=1e-9)
    assert mean[1] / events == pytest.approx(math.exp(-mu), rel=1e-6)
    assert mean[0] / events == pytest.approx(mu * math.exp(-mu), rel=1e-6)
    assert mean[2] / events == pytest.approx(1 - math.exp(-mu) * (1 + mu), rel=1e-3)
    assert pile_up_probability(n, 1e-6) == pytest.approx(1 - math.exp(-mu))


def test_pile_up_of_three_photons_uses_higher_orders():
    det = _pile_up_detector([Band("triple", nm(480), nm(600), nm(533))])
    n, T = 2e5, 0.01
    mu = n * 1e-6
    mean = det.expected_frame(_uniform(1), np.array([n]), T, out_of_band=True)[:, 0, 0]
    events = T * n / (1 + n * 1e-5)
    assert mean[0] / events == pytest.approx(mu**2 / 2 * math.exp(-mu), rel=2e-3)
    assert mean[3] / events == pytest.approx(1 - math.exp(-mu) * (1 + mu + mu**2 / 2), rel=2e-2)


# ---------------------------------------------------------------- dark, hot and dead pixels
def test_dark_hot_and_dead_pixels():
    dead = np.array([[False, True, False]])
    hot = np.array([[False, False, True]])
    det = MKIDArray(ZYJH, np.array([b.centre_m for b in ZYJH]), (1, 3), energy_resolution=2000,
                    dark_rate=2.0, hot_pixel_rate=500.0, dead_pixels=dead, hot_pixels=hot,
                    max_count_rate=None)
    mean = det.expected_frame(np.zeros((4, 1, 3)), np.zeros(4), 10.0, out_of_band=True)
    assert mean[:, 0, 1].sum() == 0.0  # dead
    assert mean[:, 0, 0].sum() == pytest.approx(10 * dead_time_rate(2.0, 1e-5), rel=1e-9)
    assert mean[:, 0, 2].sum() == pytest.approx(10 * dead_time_rate(502.0, 1e-5), rel=1e-9)
    # dark energies are uniform over the band range: bands get their share of the energy span
    e_lo, e_hi = H_C / nm(1780), H_C / nm(830)
    share = np.array([(H_C / b.start_m - H_C / b.end_m) / (e_hi - e_lo) for b in ZYJH])
    np.testing.assert_allclose(mean[:4, 0, 0] / mean[:, 0, 0].sum(), share, atol=2e-3)
    assert det.beammap.flagged.tolist() == [[False, True, True]]


# ------------------------------------------------------------------------ count-rate cap
def test_mec_count_rate_cap_warns_and_holds_the_cap():
    """Paper Sec. 7.2: a 10th-magnitude K/M star gives ~20k photons/pixel/s over Z-H; MEC
    saturates at 5k/pixel/s, so an ND filter is needed brighter than ~12th magnitude."""
    cfg = DetectorConfig(kind="mkid", preset="mec")
    wl = np.array([b.centre_m for b in ZYJH])
    det = MKIDArray.from_config(cfg, ZYJH, wl, (1, 1), np.random.default_rng(0))
    bright = np.full(4, 20e3 / 4)  # photons/pixel/s at the detector
    with pytest.warns(CountRateWarning, match="neutral-density filter of optical density >= 0.0[0-9]"):
        mean = det.expected_frame(_uniform(4), bright, 1.0, out_of_band=True)
    assert mean.sum() == pytest.approx(5000.0, rel=1e-9)
    assert det.n_saturated == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        det.expected_frame(_uniform(4), bright, 1.0)  # warned once per detector, still counted
        faint = bright * 10 ** (-0.4 * 2)  # 12th magnitude: no warning
        det.expected_frame(_uniform(4), faint, 1.0)
    assert det.n_saturated == 2


def test_cap_optical_density():
    wide = Band("all", nm(500), nm(3000), nm(1000))
    det = MKIDArray([wide], np.array([nm(1000)]), (1, 1), quantum_efficiency=1.0, dark_rate=0.0)
    with pytest.warns(CountRateWarning, match=r"optical density >= 0\.58"):
        det.expected_frame(_uniform(1), np.array([2e4]), 1.0)  # log10(2e4 * 0.95 / 5e3)


# --------------------------------------------------- frame mode and event mode: one model
def _events_binned(det, intensity, rates, frame_time, n_calls, frames_per_call, rng):
    lists = [det.events(intensity, rates, frame_time * frames_per_call, rng, t0=k * frame_time * frames_per_call)
             for k in range(n_calls)]
    # hot pixels are flagged in the detector's beam map: bin them too, to compare with the model
    ds = bin_photons(PhotonList.concatenate(lists), det.bands, frame_rate=1 / frame_time, include_flagged=True)
    assert ds.attrs["n_outside_frames"] == 0 and ds.attrs["n_flagged_pixels"] == 0
    counts = np.concatenate([ds.counts.values, ds.out_of_band.values[:, None]], axis=1)
    assert counts.shape[0] == n_calls * frames_per_call
    return counts


REGIMES = {
    # rates are photons/s per pixel at the detector (before QE)
    "mec-like": dict(kw={}, rates=[2000.0, 1500.0, 3000.0]),
    "dead-time and pile-up": dict(
        kw=dict(quantum_efficiency=0.8, dead_time=10e-6, pile_up_window=2e-6, max_count_rate=None),
        rates=[6e4, 8e4, 1e5]),
    "capped": dict(kw=dict(max_count_rate=1000.0), rates=[4000.0, 3000.0, 5000.0]),
}


@pytest.mark.parametrize("regime", list(REGIMES))
def test_binned_events_agree_with_expected_and_frame_mode(regime):
    spec = REGIMES[regime]
    wl = np.array([nm(880), nm(1250), nm(1600)])  # Z, J, H centres
    scale = np.array([[1.0, 1.0, 1.5], [0.7, 1.0, 1.0]])  # pixel-to-pixel R spread, 3 groups
    det = MKIDArray(ZYJH, wl, (2, 3), dark_rate=50.0, hot_pixels=np.eye(2, 3, dtype=bool),
                    hot_pixel_rate=300.0, resolution_scale=scale, n_resolution_groups=3, **spec["kw"])
    rng = np.random.default_rng(7)
    intensity = rng.uniform(0.5, 1.5, (3, 2, 3))
    intensity /= intensity.sum((1, 2), keepdims=True)
    rates = np.array(spec["rates"]) * 6
    T, n_frames = 2e-3, 400
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CountRateWarning)
        expected = det.expected_frame(intensity, rates, T, out_of_band=True)
        counts = _events_binned(det, intensity, rates, T, 20, n_frames // 20, rng)
        frames = np.stack([det.frame(intensity, rates, T, rng, out_of_band=True) for _ in range(n_frames)])
    assert expected.min() > 0.01  # every (band, pixel) cell gets counts
    err = np.sqrt(expected / n_frames)  # Poisson error of a mean (dead time makes it smaller)
    z_events = (counts.mean(0) - expected) / err
    z_frames = (frames.mean(0) - expected) / err
    assert np.abs(z_events).max() < 4.5, z_events
    assert np.abs(z_frames).max() < 4.5, z_frames
    # all recorded events of the whole array: the mean to within 4 Poisson errors
    total, total_expected = counts.sum((1, 2, 3)).mean(), expected.sum()
    assert abs(total - total_expected) < 4 * math.sqrt(total_expected / n_frames)


def test_event_mode_counts_are_sub_poisson_under_dead_time():
    wide = Band("all", nm(500), nm(3000), nm(1000))
    det = MKIDArray([wide], np.array([nm(1000)]), (2, 2), quantum_efficiency=1.0, dark_rate=0.0,
                    dead_time=10e-6, pile_up_window=0.0, max_count_rate=None)
    n = 2e5  # n tau = 2: a third of the photons are recorded
    rng = np.random.default_rng(3)
    counts = _events_binned(det, _uniform(1, (2, 2)), np.array([4 * n]), 2e-3, 10, 60, rng)
    total = counts.sum(1).reshape(-1)
    m_T = dead_time_rate(n, 10e-6) * 2e-3
    assert total.mean() == pytest.approx(m_T, rel=0.01)
    # renewal theory: var = m T / (1 + n tau)^2 = mean / 9
    assert total.var() == pytest.approx(m_T / 9, rel=0.15)


def test_events_are_sorted_timed_and_offset():
    det = MKIDArray(ZYJH, np.array([b.centre_m for b in ZYJH]), (2, 2), max_count_rate=None)
    ph = det.events(_uniform(4, (2, 2)), np.full(4, 4e4), 5e-3, np.random.default_rng(1), t0=0.25)
    assert ph.unix_start == pytest.approx(0.25) and ph.exposure == pytest.approx(5e-3)
    assert len(ph) > 100
    assert ph.time_us.max() < 5000
    key = ph.resid.astype(np.int64) * 10**6 + ph.time_us
    assert np.all(np.diff(key) >= 0)
    assert np.all(np.isfinite(ph.wavelength_nm)) and ph.wavelength_nm.min() > 0
    # consecutive events of a pixel are at least one dead time apart (1 us clock)
    same = np.diff(ph.resid.astype(np.int64)) == 0
    assert np.diff(ph.time_us.astype(np.int64))[same].min() >= 9


# ------------------------------------------------------------------------- ideal detector
def test_ideal_detector_counts_each_wavelength_in_its_band():
    wl = np.array([nm(880), nm(950), nm(1250)])  # 950 nm falls between Z and Y
    det = IdealDetector(ZYJH, wl, (2, 2), photon_noise=False)
    np.testing.assert_array_equal(det.response_matrix[:, 0], [1, 0, 0, 0])
    np.testing.assert_array_equal(det.response_matrix[:, 2], [0, 0, 1, 0])
    assert det.out_of_band_probability.tolist() == [0.0, 1.0, 0.0]
    intensity = _uniform(3, (2, 2))
    mean = det.expected_frame(intensity, np.array([400.0, 100.0, 800.0]), 0.5)
    np.testing.assert_allclose(mean[:, 0, 0], [50.0, 0.0, 100.0, 0.0])
    np.testing.assert_array_equal(det.frame(intensity, np.array([400.0, 100.0, 800.0]), 0.5, None), mean)
    ph = det.events(intensity, np.array([400.0, 100.0, 800.0]), 0.5, np.random.default_rng(2))
    assert set(np.round(ph.wavelength_nm).astype(int)) == {880, 950, 1250}
    noisy = IdealDetector(ZYJH, wl, (2, 2))
    frames = np.stack([noisy.frame(intensity, np.array([400.0, 100.0, 800.0]), 0.5, np.random.default_rng(k))
                       for k in range(300)])
    assert frames[:, 2].var() == pytest.approx(100.0, rel=0.2)  # Poisson


# ---------------------------------------------------------------- configuration and presets
def test_presets_fill_unset_fields_and_explicit_fields_override():
    wl = np.array([b.centre_m for b in ZYJH])
    rng = np.random.default_rng(0)
    mec = MKIDArray.from_config(DetectorConfig(kind="mkid", preset="mec"), ZYJH, wl, (4, 4), rng)
    assert (mec.qe == 0.3).all() and mec.R0 == 19 and mec.lambda0 == DEFAULT_LAMBDA0_M
    assert mec.dead_time == 10e-6 and mec.pile_up_window == 1e-6 and mec.max_count_rate == 5000
    assert mec.dark_rate == pytest.approx(1.8e-3)
    assert DETECTOR_PRESETS["mec"].n_pixels == 140 * 146 == 20440
    elt = MKIDArray.from_config(DetectorConfig(kind="mkid", preset="elt", energy_resolution=30), ZYJH, wl, (4, 4), rng)
    assert (elt.qe == 0.8).all() and elt.R0 == 30
    assert DETECTOR_PRESETS["elt"].n_pixels > 125_664  # four 200-pixel circular pupils
    default = MKIDArray.from_config(DetectorConfig(kind="mkid"), ZYJH, wl, (4, 4), rng)
    assert default.R0 == 19 and (default.qe == 0.3).all()


def test_bad_pixel_fractions_and_build_detector():
    wl = np.array([b.centre_m for b in ZYJH])
    cfg = DetectorConfig(kind="mkid", dead_pixel_fraction=0.1, hot_pixel_fraction=0.05)
    det = build_detector(cfg, ZYJH, wl, (10, 20), np.random.default_rng(4))
    assert isinstance(det, MKIDArray)
    assert det.dead_pixels.sum() == 20 and det.hot_pixels.sum() == 10
    assert not (det.dead_pixels & det.hot_pixels).any()
    ideal = build_detector(DetectorConfig(kind="ideal", photon_noise=False), ZYJH, wl, (10, 20),
                           np.random.default_rng(4))
    assert isinstance(ideal, IdealDetector) and not ideal.photon_noise


def test_invalid_inputs_raise_clear_errors():
    wl = np.array([b.centre_m for b in ZYJH])
    with pytest.raises(ValueError, match="pile_up_window"):
        MKIDArray(ZYJH, wl, (2, 2), dead_time=1e-6, pile_up_window=2e-6)
    det = MKIDArray(ZYJH, wl, (2, 2))
    with pytest.raises(ValueError, match=r"intensity: shape \(4, 3, 3\)"):
        det.frame(np.zeros((4, 3, 3)), np.ones(4), 1e-3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rates: photon rates must be finite"):
        det.expected_frame(np.zeros((4, 2, 2)), -np.ones(4), 1e-3)
    with pytest.raises(ValueError, match="exposure"):
        det.expected_frame(np.zeros((4, 2, 2)), np.ones(4), 0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        MKIDArray(ZYJH, wl[::-1], (2, 2))


def test_frame_counts_are_poisson_about_the_expected_frame():
    # the loop's frame-mode draw, paper-size detector (108 x 108, 4 bands); its cost is in
    # benchmarks/mkid_frame.py. Counts must be integers, Poisson about expected_frame:
    # sum over 300 frames of a cell ~ Poisson(300 m), so per band the total's z-score is
    # N(0, 1) and the variance/mean ratio of each cell is 1 within its sampling error.
    wl = np.array([b.centre_m for b in ZYJH])
    det = MKIDArray(ZYJH, wl, (108, 108))
    rng = np.random.default_rng(0)
    intensity = rng.random((4, 108, 108)).astype(np.float32)
    intensity /= intensity.sum((1, 2), keepdims=True)
    rates, exposure = np.full(4, 3e6), 2e-3
    mean = det.expected_frame(intensity, rates, exposure)
    frames = np.array([det.frame(intensity, rates, exposure, rng) for _ in range(300)])
    assert frames.dtype.kind == "i" and frames.shape == (300, 4, 108, 108) and frames.min() >= 0
    total, expected = frames.sum((0, 2, 3)), 300 * mean.sum((1, 2))
    z = (total - expected) / np.sqrt(expected)
    assert np.all(np.abs(z) < 4), z  # 4 sigma: fails once in ~16,000 bands by chance
    # pooled variance / mean per band, sum_c s_c^2 / sum_c m_c over the 11,664 cells: 1 for
    # Poisson counts, with Var(s^2) = m / n + 2 m^2 / (n - 1) for n = 300 frames (Poisson
    # moments: kappa_2 = kappa_4 = m)
    n = frames.shape[0]
    ratio = frames.var(0, ddof=1).sum((1, 2)) / mean.sum((1, 2))
    sd = np.sqrt((mean / n + 2 * mean**2 / (n - 1)).sum((1, 2))) / mean.sum((1, 2))
    assert np.all(np.abs(ratio - 1) < 4 * sd), (ratio, sd)
    assert np.all(sd < 0.01)  # the test resolves a 4% departure from Poisson
    # band leakage: each band's share of the counts is the response matrix's (low rates: the
    # dead-time and pile-up corrections are below 1%)
    share = total / total.sum()
    model = (det.response_matrix @ (intensity.reshape(4, -1) * rates[:, None]).sum(1))
    np.testing.assert_allclose(share, model / model.sum(), atol=0.01)


def test_photon_file_header_keys_for_the_pipeline():
    # the keys mkidpipeline's Photontable needs (docs/mkid.md, "Header"), from the detector
    wl = np.array([b.centre_m for b in ZYJH])
    det = MKIDArray(ZYJH, wl, (2, 2), energy_resolution=19.0, resolution_wavelength=410e-9, dead_time=10e-6)
    head = det.header()
    assert head["dead_time"] == pytest.approx(10.0)  # [us]
    assert head["min_wavelength"] == pytest.approx(ZYJH[0].start_m * 1e9)
    assert head["max_wavelength"] == pytest.approx(ZYJH[-1].end_m * 1e9)
    # alpha = 1: FWHM_E = E0 / R0 at every energy; E0 = hc / 410 nm = 3.0240 eV (CODATA h, c, e)
    assert head["energy_resolution"] == pytest.approx(3.0240 / 19 / 2, rel=1e-4)
    fano = MKIDArray(ZYJH, wl, (2, 2), energy_resolution=19.0, resolution_wavelength=410e-9,
                     resolution_exponent=0.5).header()
    # alpha = 1/2: FWHM_E = sqrt(E E0) / R0, smallest at the longest wavelength (H end)
    e_min = 1239.842 / (ZYJH[-1].end_m * 1e9)
    assert fano["energy_resolution"] == pytest.approx((e_min * 3.0240) ** 0.5 / 19 / 2, rel=1e-4)
    ideal = IdealDetector(ZYJH, wl, (2, 2)).header()
    assert ideal["dead_time"] == 0.0 and ideal["energy_resolution"] == 0.1  # pipeline's MEC step


def test_unlit_pixels_shortcut_gives_the_full_computation():
    # unlit pixels are computed once per (resolution group, dark rate) and copied; a tiny
    # intensity on them (1e-300: numerically nothing) forces the block computation instead
    wl = np.array([b.centre_m for b in ZYJH])
    rng = np.random.default_rng(3)
    shape = (12, 15)
    dead, hot = np.zeros(shape, bool), np.zeros(shape, bool)
    dead[0, :3] = True
    hot[5, 5] = hot[11, 14] = hot[2, 7] = True
    det = MKIDArray(ZYJH, wl, shape, dead_pixels=dead, hot_pixels=hot, hot_pixel_rate=3e4,
                    resolution_scale=rng.uniform(0.7, 1.3, shape), n_resolution_groups=3)
    intensity = rng.random((4,) + shape) * (rng.random(shape) < 0.5)  # half the pixels unlit
    rates = np.full(4, 4e5)
    with pytest.warns(CountRateWarning):  # hot pixels of 3e4 counts/s pass the 5000 cap: capped too
        split = det.expected_frame(intensity, rates, 1e-2, out_of_band=True)
    forced = det.expected_frame(np.where(intensity > 0, intensity, 1e-300), rates, 1e-2, out_of_band=True)
    np.testing.assert_allclose(split, forced, rtol=1e-12, atol=1e-300)
    assert split[:, hot & (intensity[0] == 0)].sum() > 0 and split[:, dead].sum() == 0


def test_sparse_poisson_draw_of_unlit_cells_is_poisson():
    # K ~ Poisson(sum m), cells ~ multinomial(m / sum m): each cell Poisson(m) independently.
    # Checked per cell (mean, variance) and on the joint law (the two cells' covariance is 0)
    from polypwfs.wfs.mkid import _sparse_poisson

    rng = np.random.default_rng(11)
    mean = np.array([[0.02, 0.3, 0.0], [1.5, 0.05, 0.2]])
    n = 40000
    draws = np.array([_sparse_poisson(mean, rng) for _ in range(n)])
    m, v = draws.mean(0), draws.var(0)
    # standard errors: sqrt(m / n) for the mean, sqrt((m + 2 m^2) / n) for the variance
    assert np.all(np.abs(m - mean) <= 4 * np.sqrt(mean / n) + 1e-12)
    assert np.all(np.abs(v - mean) <= 4 * np.sqrt((mean + 2 * mean**2) / n) + 1e-12)
    assert draws[:, 0, 2].max() == 0  # a zero mean stays zero
    cov = np.cov(draws[:, 1, 0], draws[:, 0, 1])[0, 1]
    assert abs(cov) < 4 * np.sqrt(1.5 * 0.3 / n)  # independent cells
    # P(0) = exp(-m) for the largest cell: 0.2231 (binomial standard error 0.0021)
    assert (draws[:, 1, 0] == 0).mean() == pytest.approx(np.exp(-1.5), abs=0.01)


def _poisson_consistent(draws: np.ndarray, mu: float) -> bool:
    """Mean, variance and tail of ``draws`` against scipy.stats.poisson(mu), at 5 sigma.

    Standard errors: sqrt(mu / n) for the mean, sqrt((mu + 2 mu^2) / n) for the variance
    (fourth central moment mu + 3 mu^2), and the binomial sqrt(p (1 - p) / n) for the tail
    probabilities P(X >= k) at the 90th, 99th and 99.9th percentiles (scipy's ppf)."""
    from scipy import stats

    n = draws.size
    ok = abs(draws.mean() - mu) <= 5 * np.sqrt(mu / n)
    ok &= abs(draws.var() - mu) <= 5 * np.sqrt((mu + 2 * mu**2) / n)
    for q in (0.9, 0.99, 0.999):
        k = stats.poisson.ppf(q, mu)
        p = stats.poisson.sf(k - 1, mu)  # P(X >= k)
        ok &= abs((draws >= k).mean() - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-12
    return bool(ok)


@pytest.mark.parametrize("mu", [0.03, 0.8, 1.99, 2.01, 7.0, 300.0])
def test_poisson_counts_match_scipy_poisson_at_low_and_high_means(mu):
    # poisson_counts draws by inversion up to SMALL_MEAN_MAX = 2 and with numpy's sampler above
    # (both sides of the switch are tested); mixed arrays take both paths in one call
    from polypwfs.wfs.mkid import poisson_counts

    rng = np.random.default_rng(21)
    n = 400_000
    draws = poisson_counts(np.full((4, n // 4), mu), rng)
    assert draws.dtype == np.int64 and draws.shape == (4, n // 4)
    assert _poisson_consistent(draws.ravel(), mu)
    mixed = poisson_counts(np.tile([mu, 0.0, 50.0], n // 3), rng)
    assert _poisson_consistent(mixed[0::3], mu) and mixed[1::3].max() == 0
    assert _poisson_consistent(mixed[2::3], 50.0)


@pytest.mark.parametrize("mu", [0.8, 1.99, 7.0])
def test_poisson_check_rejects_wrong_models(mu):
    # the check above has the power to see a wrong model: a rounded normal (the normal
    # approximation), a 2% bias of the mean, and an over-dispersed (negative binomial) draw
    rng = np.random.default_rng(22)
    n = 400_000
    normal = np.maximum(np.rint(rng.normal(mu, np.sqrt(mu), n)), 0)
    assert not _poisson_consistent(normal, mu)
    assert not _poisson_consistent(rng.poisson(1.02 * mu, n), mu)
    r = 20.0  # negative binomial with mean mu and variance mu (1 + mu / r)
    assert not _poisson_consistent(rng.negative_binomial(r, r / (r + mu), n), mu)
    assert _poisson_consistent(rng.poisson(mu, n), mu)


def test_frame_counts_are_poisson_about_the_expected_frame():
    # MKIDArray.frame draws each (band, pixel) independently about expected_frame: the mean
    # over frames converges to it and the variance equals the mean (Poisson) per band
    rng = np.random.default_rng(23)
    bands = resolve_bands(["J", "H"])
    wl = np.array([b.centre_m for b in bands])
    det = MKIDArray(bands, wl, (6, 6), dead_time=0.0, pile_up_window=0.0, dark_rate=0.0, max_count_rate=None)
    intensity = np.zeros((2, 6, 6))
    intensity[:, :3] = rng.uniform(0.5, 1.5, (2, 3, 6))
    rates = np.array([2e3, 3e4])  # about 0.6 and 9 counts per pixel: both samplers
    mean = det.expected_frame(intensity, rates, 1e-3)
    n = 20000
    draws = np.array([det.frame(intensity, rates, 1e-3, rng) for _ in range(n)])
    lit = mean > 0
    err = np.abs(draws.mean(0) - mean)[lit] / np.sqrt(mean[lit] / n)
    assert err.max() < 5 and np.all(draws[:, ~lit] == 0)
    pooled = ((draws - mean) ** 2).mean(0)[lit] / mean[lit]  # variance / mean, 1 for Poisson
    assert abs(pooled.mean() - 1) < 5 * np.sqrt(2 / (n * lit.sum()))
