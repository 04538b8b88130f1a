"""og_tracking (H7, H8, H9): the directions of the paper's claims at ci size, and the judges."""

import copy

import numpy as np
import pytest

from polypwfs.studies import get_study
from polypwfs.studies.claims import load_claims
from polypwfs.studies.og_tracking import case_key, judge_h7, judge_h8, judge_h9


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("og_tracking")
    table = get_study("og_tracking")(out, size="ci")
    return out, table


@pytest.mark.slow
def test_compensation_helps_more_at_8_cm_than_at_16_cm(study):
    # H8 direction: the optical gains are far from 1 at r0 = 8 cm (Z band < 0.5 at low order,
    # docs/optical-gains.md) and close to 1 at 16 cm, so 1/g compensation gains more at 8 cm
    gain = study[1]["strehl_gain"]
    for case in (2, 4):
        g8, g16 = gain[case_key(case, 500, 0.08)], gain[case_key(case, 500, 0.16)]
        assert g8 > 0.01
        assert g8 > g16 + 0.01


@pytest.mark.slow
def test_compensation_rescues_the_slow_loop(study):
    # H9 direction: at 250 Hz the uncompensated loop (effective gain g * OG) is worse than at
    # 500 Hz and the compensation gains more there
    cases, gain = study[1]["cases"], study[1]["strehl_gain"]
    for case in (2, 4):
        k250, k500 = case_key(case, 250, 0.08), case_key(case, 500, 0.08)
        assert cases[f"{k250}_nocomp"]["strehl_k"] < cases[f"{k500}_nocomp"]["strehl_k"]
        assert gain[k250] > gain[k500] > 0


@pytest.mark.slow
def test_r0_is_tracked_and_more_bands_track_better(study):
    # H7: in noise-free closed loop the fits are stable at 8 cm (scatter of a few per cent, the
    # paper's "highly stable"); the four-band case 2 finds r0 within 10% (ci: 8.1 cm), the
    # two-band case 4 (Z, Y: a short lever arm in wavelength) is biased low (ci: 6.1 cm)
    cases = study[1]["cases"]
    for case in (2, 4):
        row = cases[f"{case_key(case, 500, 0.08)}_comp"]
        assert row["r0_std_m"] < 0.1 * 0.08 and row["r0_fits"] > 0
        # the tracked ratios follow the PSF truth (ci: rms errors 0.01-0.05)
        assert row["ratio_rms_error"] < 0.1
    assert cases[f"{case_key(2, 500, 0.08)}_comp"]["r0_mean_m"] == pytest.approx(0.08, rel=0.1)
    # at 16 cm the four-band case 2 tracks better than the two-band case 4 (ci: errors 0.08 vs 0.24)
    e2 = cases[f"{case_key(2, 500, 0.16)}_comp"]["r0_error"]
    e4 = cases[f"{case_key(4, 500, 0.16)}_comp"]["r0_error"]
    assert e2 < 0.6 * e4


@pytest.mark.slow
def test_figure_and_headline_written(study):
    out, table = study
    assert (out / "figure.png").stat().st_size > 10_000
    assert set(table) == {"cases", "strehl_gain"}


# --------------------------------------------------------------------------- judges
def _row(case, rate, r0, comp, strehl, r0_mean=None, r0_std=None):
    r0_mean = r0 if r0_mean is None else r0_mean
    r0_std = 0.02 * r0 if r0_std is None else r0_std
    return {"case": case, "frame_rate_hz": float(rate), "r0_true_m": r0, "compensation": comp, "status": 0,
            "strehl_k": strehl, "r0_mean_m": r0_mean, "r0_std_m": r0_std,
            "r0_error": float(np.hypot(r0_mean - r0, r0_std) / r0)}


def _headline(sr=None, r0_16=None):
    """A paper-like headline: SR (case, rate, r0) -> (no comp, comp), r0 tracking errors at 16 cm."""
    sr = sr or {}
    r0_16 = r0_16 or {1: 0.01, 2: 0.015, 3: 0.05, 4: 0.06, 5: 0.04}
    cases, gain = {}, {}
    for case in (1, 2, 3, 4, 5):
        for r0 in (0.08, 0.16):
            rates = (100, 250, 500, 1000) if case in (2, 4) else (500,)
            for rate in rates:
                off, on = sr.get((case, rate, r0), (0.65, 0.76) if r0 == 0.08 else (0.92, 0.93))
                if rate == 250 and r0 == 0.08 and (case, rate, r0) not in sr:
                    off, on = 0.15, 0.55  # the paper's Fig. sr_vs_freq
                std = r0_16[case] * r0 if r0 == 0.16 else None
                k = case_key(case, rate, r0)
                cases[f"{k}_nocomp"] = _row(case, rate, r0, False, off, r0_std=std)
                cases[f"{k}_comp"] = _row(case, rate, r0, True, on, r0_std=std)
                gain[k] = on - off
    return {"og_tracking": {"cases": cases, "strehl_gain": gain}}


def test_judges_are_registered():
    claims = load_claims()
    assert {"H7", "H8", "H9"} <= set(claims)
    assert claims["H9"].studies == ("og_tracking",)


def test_h7_verdicts():
    assert judge_h7(_headline()).status == "reproduced"
    # the two-band case 5 tracks as well as case 2 at 16 cm: only the mean ranking holds
    assert judge_h7(_headline(r0_16={1: 0.01, 2: 0.03, 3: 0.05, 4: 0.06, 5: 0.02})).status == "partly"
    # the opposite ranking, and r0 at 8 cm off by 30%
    h = _headline(r0_16={1: 0.06, 2: 0.05, 3: 0.01, 4: 0.01, 5: 0.02})
    for row in h["og_tracking"]["cases"].values():
        if row["r0_true_m"] == 0.08:
            row["r0_mean_m"] = 0.056
    assert judge_h7(h).status == "not reproduced"


def test_h8_verdicts():
    assert judge_h8(_headline()).status == "reproduced"  # +0.11 at 8 cm, +0.01 at 16 cm
    small = {(c, 500, 0.08): (0.70, 0.72) for c in range(1, 6)}  # +0.02: helps, not markedly
    assert judge_h8(_headline(small)).status == "partly"
    worse = {(c, 500, 0.08): (0.72, 0.70) for c in range(1, 6)}  # compensation hurts
    assert judge_h8(_headline(worse)).status == "not reproduced"


def test_h9_verdicts():
    assert judge_h9(_headline()).status == "reproduced"
    h = _headline({(2, 250, 0.08): (0.29, 0.58)})  # case 2 uncompensated above 0.2
    v = judge_h9(h)
    assert v.status == "partly" and v.numbers["case2_250Hz_8cm_strehl_nocomp"] == 0.29
    assert judge_h9(_headline({(4, 250, 0.08): (0.3, 0.4)})).status == "not reproduced"
    broken = copy.deepcopy(_headline())
    del broken["og_tracking"]["cases"][f"{case_key(4, 250, 0.08)}_comp"]
    assert judge_h9(broken).status == "not reproduced"
