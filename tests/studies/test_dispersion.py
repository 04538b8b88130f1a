"""dispersion study (H3): Smith (1993) refraction on Maunakea, at --size ci (the same protocol)."""

import numpy as np
import pytest

from polypwfs.studies import get_study
from polypwfs.studies.claims import load_claims
from polypwfs.studies.dispersion import dispersion_task


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("dispersion")
    headline, results = get_study("dispersion").run(out, size="ci", workers=1)
    return out, headline, results.sel(repeat=0)


def test_smith_values_equal_the_independent_check(study):
    _, h, _ = study
    # physics_checks.md: Smith (n-1) 1e6 = 172.617 at 640 nm, 170.584 at 1650 nm; 0.419" at 45 deg
    assert h["smith_refractivity_ppm_640nm"] == pytest.approx(172.617, abs=1e-3)
    assert h["smith_refractivity_ppm_1650nm"] == pytest.approx(170.584, abs=1e-3)
    assert h["dispersion_640_1650nm_45deg_arcsec"] == pytest.approx(0.419, abs=5e-4)
    # the standard formulas (physics_checks.md: Owens 0.4191", Ciddor 0.4197", Edlen 0.4192") agree
    by_model = h["dispersion_640_1650nm_45deg_arcsec_by_model"]
    assert by_model["owens"] == pytest.approx(0.4191, abs=2e-4)
    assert by_model["ciddor"] == pytest.approx(0.4197, abs=2e-4)
    assert by_model["edlen"] == pytest.approx(0.4192, abs=2e-4)


def test_refraction_decreases_with_wavelength(study):
    # normal dispersion of air: n - 1 falls with wavelength, so red light is refracted less and its
    # image lies further from the 640 nm one the redder it is
    _, _, r = study
    for model in r["task_model"].values:
        n = r["refractivity_ppm"].sel(task_model=model, task_zenith_deg=45.0).values
        assert np.all(np.diff(n) < 0), model
        d = r["dispersion_mas"].sel(task_model=model, task_zenith_deg=45.0).values
        assert d[0] == 0.0 and np.all(np.diff(d) > 0), model


def test_dispersion_grows_as_tan_z(study):
    _, h, r = study
    d = r["dispersion_mas"].sel(task_model="smith")
    assert np.all(d.sel(task_zenith_deg=0.0).values == 0.0)
    zeniths = [z for z in r["task_zenith_deg"].values if z > 0]
    ref = d.sel(task_zenith_deg=45.0).values  # tan 45 deg = 1
    for z in zeniths:
        np.testing.assert_allclose(d.sel(task_zenith_deg=z).values[1:], np.tan(np.radians(z)) * ref[1:], rtol=1e-12)
    pairs = h["dispersion_640_1650nm_arcsec_by_zenith_deg"]
    assert all(pairs[f"{a:g}"] < pairs[f"{b:g}"] for a, b in zip(zeniths, zeniths[1:]))
    assert h["tan_z_scaling_max_relative_spread"] < 1e-12


def test_judge_on_the_study_says_the_paper_is_wrong(study):
    _, h, _ = study
    v = load_claims()["H3"].judge({"dispersion": h})
    assert v.status == "not reproduced"
    assert "paper's number is wrong" in v.notes[0]
    assert abs(v.numbers["deviation_from_independent_check_percent"]) < 0.2


def test_judge_h3_on_hand_made_headlines():
    judge = load_claims()["H3"].judge

    def h(value):
        return {"dispersion": {"dispersion_640_1650nm_45deg_arcsec": value}}

    assert judge(h(0.401)).status == "reproduced"
    wrong_paper = judge(h(0.4185))
    assert wrong_paper.status == "not reproduced" and "paper's number is wrong" in wrong_paper.notes[0]
    ours_wrong = judge(h(0.45))
    assert ours_wrong.status == "not reproduced" and "error in this package" in ours_wrong.notes[0]


def test_task_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"^task\.model: must be one of smith"):
        dispersion_task(None, {"model": "hohenkerk", "zenith_deg": 45.0})
    with pytest.raises(ValueError, match=r"^task\.zenith_deg: must be a number in \[0, 90\)"):
        dispersion_task(None, {"model": "smith", "zenith_deg": 95.0})
    with pytest.raises(ValueError, match=r"^task\.pressure: unknown parameter"):
        dispersion_task(None, {"zenith_deg": 45.0, "pressure": 1.0})
