"""case1_bands study (H14): the Case-1 bands from R0 = 19 against the paper's table, at --size ci."""

import csv
from pathlib import Path

import numpy as np
import pytest

from polypwfs.studies import get_study
from polypwfs.studies.case1_bands import case1_task
from polypwfs.studies.claims import load_claims

DATA = Path(__file__).parent.parent / "data"


def _paper_table() -> np.ndarray:
    """(6, 3) centre, start, end [nm] of the paper's Table tab:Case_1 (tests/data/case1_bands.csv)."""
    lines = [line for line in (DATA / "case1_bands.csv").read_text().splitlines() if line and not line.startswith("#")]
    return np.array([[float(r["centre_nm"]), float(r["start_nm"]), float(r["end_nm"])] for r in csv.DictReader(lines)])


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("case1_bands")
    headline, results = get_study("case1_bands").run(out, size="ci", workers=1)
    return out, headline, results


def test_bands_match_the_paper_table(study):
    _, h, _ = study
    paper = _paper_table()
    ours = np.array([[b["centre_nm"], b["start_nm"], b["end_nm"]] for b in h["bands"]])
    assert h["lambda0_nm"] == 410.0 and h["n_bands"] == len(paper) == 6
    # docs/bands.md: every edge and centre within 1.5% of the printed table (largest 0.33%)
    np.testing.assert_allclose(ours, paper, rtol=0.015)
    assert h["max_edge_deviation_nm"] == pytest.approx(np.max(np.abs(ours[:, 1:] - paper[:, 1:])), abs=1e-9)
    assert h["max_edge_deviation_nm"] < 6.0  # 1765.8 nm vs the printed 1760 nm (docs/bands.md)
    # contiguous from 800 nm, widths growing (Delta lambda = lambda^2 / (R0 lambda0))
    assert ours[0, 1] == pytest.approx(800.0, abs=1e-9)
    np.testing.assert_allclose(ours[1:, 1], ours[:-1, 2], rtol=0, atol=1e-9)
    assert np.all(np.diff(ours[:, 2] - ours[:, 1]) > 0)


def test_r0_at_400nm_gives_narrower_bands_and_only_five(study):
    # docs/bands.md: with lambda0 = 400 nm the bands are 2.5% narrower and only five fit (the
    # sixth would end at 1812 nm > 1800 nm)
    _, h, _ = study
    other = h["by_lambda0_nm"]["400"]
    assert other["n_bands"] == 5
    assert other["max_edge_deviation_nm"] > h["max_edge_deviation_nm"]


def test_judge_on_the_study(study):
    _, h, _ = study
    assert load_claims()["H14"].judge({"case1_bands": h}).status == "reproduced"


def test_judge_h14_on_hand_made_headlines():
    judge = load_claims()["H14"].judge

    def h(n, edge_pct, centre_pct=0.1):
        return {"case1_bands": {"n_bands": n, "n_bands_paper": 6, "lambda0_nm": 410.0, "max_edge_deviation_nm": 1.0,
                                "max_centre_deviation_nm": 1.0, "max_edge_deviation_percent": edge_pct,
                                "max_centre_deviation_percent": centre_pct}}

    assert judge(h(6, 0.3)).status == "reproduced"
    assert judge(h(6, 3.0)).status == "partly"
    assert judge(h(6, 0.3, centre_pct=2.0)).status == "partly"
    assert judge(h(6, 8.0)).status == "not reproduced"
    assert judge(h(5, 0.3)).status == "not reproduced"


def test_task_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"^task\.lambda0_nm: must be a wavelength in \[100, 2000\] nm"):
        case1_task(None, {"lambda0_nm": -5.0})
    with pytest.raises(ValueError, match=r"^task\.R0: unknown parameter"):
        case1_task(None, {"R0": 19.0})
