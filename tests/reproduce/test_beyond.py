"""The goals of the studies beyond the paper (issue #10), judged on hand-made headlines.

Each goal must read ``met`` on a headline that meets it and ``not met`` on one that misses it by a
little, on either side of the issue's number. The headlines carry only the keys the judges read;
their values are the committed full-size ones (``results/NAME*/headline.json``, quoted in
CHANGELOG.md) unless a test changes one. The report's table of each study is built from the
committed headlines.
"""

import copy
import json
import math
from pathlib import Path

import pytest

from polypwfs.reproduce import BEYOND
from polypwfs.studies.goals import judge_goal, load_goals, overall_status

DESCRIBED, GOALS = load_goals()
RESULTS = Path(__file__).resolve().parents[2] / "results"

ADC_RESIDUAL = {  # results/adc_residual/headline.json
    "correct_pv_mas_at_45deg": 0.622, "uncorrected_pv_mas_at_45deg": 251.26, "rotation_error_1deg_pv_mas_at_45deg": 5.71,
}
ADC_FEEDBACK = {  # results/adc_feedback/headline.json
    "feedback": {"chromatic_tilt_before_lambda_z_over_d": 4.567, "chromatic_tilt_after_lambda_z_over_d": 0.0563,
                 "time_first_below_goal_s": 0.9, "max_chromatic_tilt_lambda_z_over_d": 4.567},
    "sign_flipped": {"chromatic_tilt_before_lambda_z_over_d": 4.567, "chromatic_tilt_after_lambda_z_over_d": 0.557,
                     "time_first_below_goal_s": float("nan"), "max_chromatic_tilt_lambda_z_over_d": 29.21},
    "goal_lambda_z_over_d": 0.1, "source": "G2V H = 10, photon noise",
}
SEGMENT_PHASING = {  # results/segment_phasing-full/headline.json
    "capture_half_range_um": {"H": 0.80, "ZYJH": 2.575}, "window_um": {"H": 0.8197, "ZYJH": 2.5418},
    "small_piston_rms_error_nm": {"H": 20.91, "ZYJH": 9.80},
}
NCPA = {  # results/ncpa-full/headline.json
    "optical_gain_true_mean": {"Z": 0.599, "Y": 0.671, "J": 0.751, "H": 0.828},
    "over_application_measured": 1.479, "over_application_predicted_1_over_og": 1.463,
    "science_static_error_nm": {"raw_offsets": 15.28, "og_offsets_tracked": 2.64},
}
STAR_COLOUR = {"polychromatic_gain_error_max_abs": 0.00338, "broadband_gain_error_max_abs": 0.1623}  # results/star_colour-full

HEADLINES = {"adc_residual": ADC_RESIDUAL, "adc_feedback": ADC_FEEDBACK, "segment_phasing": SEGMENT_PHASING, "ncpa": NCPA,
             "star_colour": STAR_COLOUR}


def _status(goal_id: str, headline: dict) -> str:
    return judge_goal(GOALS[goal_id], headline).status


def _changed(study: str, path: str, value) -> dict:
    h = copy.deepcopy(HEADLINES[study])
    *keys, last = path.split(".")
    d = h
    for k in keys:
        d = d[k]
    d[last] = value
    return h


def test_every_goal_is_met_on_the_committed_numbers():
    for gid, g in GOALS.items():
        assert _status(gid, HEADLINES[g.study]) == "met", gid


@pytest.mark.parametrize("goal_id, path, value", [
    # issue #10, Tests: "less than 1 mas of residual over the band at 45 deg"
    ("adc_residual/right_angle", "correct_pv_mas_at_45deg", 1.05),
    # first-order residual (1 - cos(phi + 1 deg) / cos phi) x 251.26 mas = 6.24 mas, cos phi = tan 45 / tan 60:
    # 7.5 mas is 1.26 mas off (tolerance 1 mas), 4.9 mas 1.34 mas off on the other side
    ("adc_residual/wrong_angle", "rotation_error_1deg_pv_mas_at_45deg", 7.5),
    ("adc_residual/wrong_angle", "rotation_error_1deg_pv_mas_at_45deg", 4.9),
    # issue #10, item 2: "below 0.1 lambda_Z/D within 10 s, with photon noise at H = 10"
    ("adc_feedback/converges", "feedback.time_first_below_goal_s", 10.5),
    ("adc_feedback/converges", "feedback.time_first_below_goal_s", float("nan")),  # never
    ("adc_feedback/converges", "feedback.chromatic_tilt_after_lambda_z_over_d", 0.12),  # reached, then lost
    ("adc_feedback/converges", "source", "G2V H = 8, photon noise"),  # a brighter star than the goal's
    ("adc_feedback/converges", "source", "G2V H = 10, noise-free"),
    # issue #10, Tests: "it diverges with the sign flipped"
    ("adc_feedback/sign_flipped_diverges", "sign_flipped.max_chromatic_tilt_lambda_z_over_d", 4.0),
    ("adc_feedback/sign_flipped_diverges", "sign_flipped.time_first_below_goal_s", 1.2),
    # issue #10, item 6: "unambiguous capture over at least +-2 um with the four bands"
    ("segment_phasing/capture_2um", "capture_half_range_um.ZYJH", 1.95),
    # issue #10, item 6: "the error at small pistons no worse than H alone"
    ("segment_phasing/small_pistons", "small_piston_rms_error_nm.ZYJH", 21.0),
    # issue #10, Tests: one band wraps at +-lambda_H/2 = 0.822 um (H centre 1644 nm), within the 0.1 um scan step
    ("segment_phasing/single_band_wraps", "capture_half_range_um.H", 1.6),  # does not wrap where one band must
    ("segment_phasing/single_band_wraps", "capture_half_range_um.H", 0.5),  # wraps too early
    ("segment_phasing/single_band_wraps", "capture_half_range_um.ZYJH", 2.3),  # four bands short of their window
    # issue #10, item 5: over-application under OG < 1, corrected by the tracked OG
    ("ncpa/over_applied", "over_application_measured", 0.95),
    ("ncpa/over_applied", "optical_gain_true_mean.H", 1.02),
    ("ncpa/og_corrected", "science_static_error_nm.og_offsets_tracked", 16.0),
    # issue #10, item 4: per-band calibration "removes" the error (read: ten times smaller)
    ("star_colour/per_band_removes", "polychromatic_gain_error_max_abs", 0.0170),
])
def test_a_goal_missed_reads_not_met(goal_id, path, value):
    study = GOALS[goal_id].study
    assert _status(goal_id, _changed(study, path, value)) == "not met"


@pytest.mark.parametrize("goal_id, path, value", [
    ("adc_residual/right_angle", "correct_pv_mas_at_45deg", 0.95),
    ("adc_residual/wrong_angle", "rotation_error_1deg_pv_mas_at_45deg", 7.1),
    ("adc_feedback/converges", "feedback.time_first_below_goal_s", 9.9),
    ("adc_feedback/converges", "source", "M5V H = 11.5, photon noise"),  # fainter than the goal's: harder, still met
    ("segment_phasing/capture_2um", "capture_half_range_um.ZYJH", 2.0),
    ("segment_phasing/small_pistons", "small_piston_rms_error_nm.ZYJH", 20.91),  # equal: "no worse"
    ("star_colour/per_band_removes", "polychromatic_gain_error_max_abs", 0.0160),
])
def test_a_goal_just_met_reads_met(goal_id, path, value):
    study = GOALS[goal_id].study
    assert _status(goal_id, _changed(study, path, value)) == "met"


def test_a_goal_without_its_headline_is_not_run_and_a_broken_one_is_an_error():
    assert _status("adc_feedback/converges", None) == "not run"
    v = judge_goal(GOALS["adc_feedback/converges"], {"feedback": {}})
    assert v.status == "error" and "KeyError" in v.notes[0]


def test_overall_status_of_a_study():
    assert overall_status([]) is None
    assert overall_status(["met", "met"]) == "met"
    assert overall_status(["met", "not met"]) == "not met"
    assert overall_status(["not met", "not run"]) == "not run"
    assert overall_status(["met", "error", "not met"]) == "error"


@pytest.mark.parametrize("name", BEYOND)
def test_report_table_of_each_study_from_its_committed_headline(name):
    """Every row has a label, a number or a string, and a unit; the goals of the study are the
    issue's (none for the two measurement studies)."""
    candidates = [RESULTS / f"{name}{suffix}" / "headline.json" for suffix in ("-full", "", "-ci")]
    path = next((p for p in candidates if p.exists()), None)
    if path is None:
        pytest.skip(f"no committed headline for {name}")
    rows = DESCRIBED[name].rows(json.loads(path.read_text()))
    assert len(rows) >= 5
    for label, value, unit in rows:
        assert isinstance(label, str) and label and isinstance(unit, str)
        assert isinstance(value, (int, float, str)) and not isinstance(value, bool)
        if isinstance(value, float):
            assert math.isfinite(value) or "first below" in label, (name, label)
    has_goal = any(g.study == name for g in GOALS.values())
    assert has_goal == (name not in ("pupil_dispersion", "flattened_pyramid"))
