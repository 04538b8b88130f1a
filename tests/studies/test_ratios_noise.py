"""ratios_noise (H10): LSQ vs TLS optical-gain ratios with photon noise, short vs long data."""

import math

import numpy as np
import pytest

from polypwfs.optical_gain.tracking import OpticalGainTracker
from polypwfs.studies import get_study
from polypwfs.studies.claims import load_claims
from polypwfs.studies.ratios_noise import METHODS, judge_h10, ratio_deviation


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("ratios_noise")
    table, results = get_study("ratios_noise").run(out, size="ci")
    return out, table, results


@pytest.mark.slow
def test_tls_is_closer_to_the_truth_than_lsq_with_noise(study):
    h = study[1]
    free, lsq, tls = (h[m] for m in METHODS)
    # LSQ regresses on c_poly, which holds the noise of the band itself: a bias that does not
    # average out (paper Fig. LSQNoisy); TLS with the propagated noise-variance ratio removes it
    assert lsq["rms_deviation_long"] > 1.5 * free["rms_deviation_long"]
    assert tls["rms_deviation_long"] < 0.7 * lsq["rms_deviation_long"]


@pytest.mark.slow
def test_longer_data_is_smoother(study):
    h = study[1]
    for m in ("lsq_noisy", "tls_noisy"):
        # photon noise averages as 1/sqrt(T): 15x more data, about 4x less scatter expected
        assert h[m]["roughness_long"] < 0.6 * h[m]["roughness_short"]
        assert h[m]["long_s"] == pytest.approx(30 * h[m]["short_s"], rel=0.5)


@pytest.mark.slow
def test_noisy_runs_share_the_loop_and_the_truth(study):
    # compensation off and the same seed: the estimator is the only difference
    res = study[2]
    lsq, tls = res.isel(zip=1, repeat=0), res.isel(zip=2, repeat=0)
    assert float(lsq["strehl_k"]) == float(tls["strehl_k"])
    # The loop is the same bit for bit (Strehl above); the truth is the convolutional model on
    # the loop's PSF, whose threaded FFT/BLAS reductions ran in two worker processes and once
    # differed by 1 ulp (5.6e-16, a loaded full-suite run): equal to round-off, not to the bit.
    np.testing.assert_allclose(lsq["og_ratio_true"].values, tls["og_ratio_true"].values, rtol=1e-12, atol=0)
    assert (study[0] / "figure.png").stat().st_size > 10_000


@pytest.mark.slow
def test_settling_frames_stay_out_of_the_tracker(study):
    # the ci run settles for 0.1 s (50 frames) and updates every 0.05 s: the updates up to 0.1 s
    # have no tracked frame (a tracker fed from frame 0 would have ratios at 0.05 s already)
    res = study[2]
    tracked = res["og_ratio_tracked"].isel(zip=1, repeat=0)
    t = res["og_time"].values
    assert np.isnan(tracked.values[t <= 0.1 + 1e-9]).all()
    assert np.isfinite(tracked.values[np.argmax(t > 0.1 + 1e-9)]).any()


def test_long_window_holds_every_frame_from_the_start():
    # the study reads cumulative estimates from a tracker whose window is the whole run: with
    # n_blocks = 8 blocks of W // 8 frames, no frame is dropped until more than 8 (W // 8) arrive
    rng = np.random.default_rng(3)
    n_band, n_mode, window = 3, 6, 100  # blocks of 12 frames: 96 frames kept whole
    windowed = OpticalGainTracker(n_band, n_mode, window=window, n_blocks=8)
    cumulative = OpticalGainTracker(n_band, n_mode)
    for i in range(97):
        c = rng.normal(size=(n_band, n_mode)) * np.array([0.5, 0.8, 1.0])[:, None]
        windowed.update(c)
        cumulative.update(c)
        if i == 95:
            np.testing.assert_allclose(windowed.ratios(), cumulative.ratios(), rtol=1e-12)
    assert not np.allclose(windowed.ratios(), cumulative.ratios(), rtol=1e-12)  # frame 97 drops block 0


def test_ratio_deviation_by_hand():
    # 2 bands (reference last), 6 modes = radial orders 0 (mode 0), 1 (modes 1-2), 2 (modes 3-5)
    truth = np.array([[0.5, 0.6, 0.8, 0.7, 0.7, 1.0], [1, 1, 1, 1, 1, 1]])
    per_order = np.array([0.5, 0.7, 0.8])  # order means of the truth
    offset = np.array([0.1, -0.1, 0.1])
    tracked = np.vstack([np.repeat(per_order + offset, [1, 2, 3]), np.ones(6)])
    d = ratio_deviation(tracked, truth)
    assert d["rms_deviation"] == pytest.approx(0.1)
    assert d["bias"] == pytest.approx(0.1 / 3)
    # differences +-0.2 over sqrt 2
    assert d["roughness"] == pytest.approx(0.2 / math.sqrt(2))
    smooth = np.vstack([np.repeat(per_order + 0.05, [1, 2, 3]), np.ones(6)])
    assert ratio_deviation(smooth, truth)["roughness"] == pytest.approx(0.0, abs=1e-15)


def _headline(free=0.01, lsq=0.08, tls=0.02, rough_short=0.05, rough_long=0.01):
    row = lambda rms: {"status": 0, "rms_deviation_long": rms, "rms_deviation_short": 3 * rms,  # noqa: E731
                       "roughness_short": rough_short, "roughness_long": rough_long, "short_s": 1.0, "long_s": 30.0}
    return {"ratios_noise": {"lsq_noise_free": row(free), "lsq_noisy": row(lsq), "tls_noisy": row(tls)}}


def test_h10_verdicts():
    assert "H10" in load_claims()
    assert judge_h10(_headline()).status == "reproduced"
    # TLS better than LSQ, 30 s smoother, but LSQ's deviation not twice the noise-free one
    assert judge_h10(_headline(free=0.05, lsq=0.08, tls=0.06)).status == "partly"
    # TLS no better than LSQ and no smoothing with more data
    assert judge_h10(_headline(lsq=0.03, tls=0.04, rough_long=0.05)).status == "not reproduced"
    failed = _headline()
    failed["ratios_noise"]["tls_noisy"] = {"status": 1, "error": "loop diverged"}
    assert judge_h10(failed).status == "not reproduced"
