"""flux_gain study (H1, H2): the paper's flux figure and count rates, at --size ci (the same protocol)."""

import json
import math

import pytest

from polypwfs.studies import get_study
from polypwfs.studies.claims import load_claims
from polypwfs.studies.flux_gain import flux_task

HOT_TO_COOL = ["A0V", "G2V", "K0V", "K5V", "M0V", "M5V"]

# (Z+Y+J+H)/H photon ratio at fixed V, computed independently from the Tokunaga & Vacca (2005) zero
# points and Mamajek's dwarf colours (project reference physics_checks.md, "(Z+Y+J+H)/H photon ratio").
INDEPENDENT_GAIN = {"A0V": 4.54, "G2V": 3.19, "K0V": 2.91, "K5V": 2.46, "M0V": 2.31, "M5V": 2.12}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("flux_gain")
    headline, results = get_study("flux_gain").run(out, size="ci", workers=1)
    return out, headline, results


def test_headline_file_and_figure_written(study):
    out, headline, _ = study
    assert json.loads((out / "headline.json").read_text()) == headline
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_gain_falls_from_hot_to_cool_stars(study):
    # H1's direction: blue (hot) stars have relatively more Z, Y, J photons, so they gain most.
    _, h, _ = study
    assert h["spectral_types"] == HOT_TO_COOL
    gains = [h["flux_gain_zyjh_over_h"][t] for t in HOT_TO_COOL]
    assert all(a > b for a, b in zip(gains, gains[1:])), gains
    assert h["flux_gain_max"] == gains[0] and h["flux_gain_min"] == gains[-1]


@pytest.mark.parametrize("sp", HOT_TO_COOL)
def test_gain_equals_independent_computation(study, sp):
    _, h, _ = study
    assert h["flux_gain_zyjh_over_h"][sp] == pytest.approx(INDEPENDENT_GAIN[sp], rel=0.01)


def test_count_rate_is_the_flux_figure_rescaled(study):
    # The paper's derivation of H2 ("From Fig. Flux, assuming 4 pixels/subaperture and a system
    # throughput of 0.4"): per-pixel rate = flux-figure subaperture rate x 0.4 / 0.25 / 4.
    _, h, _ = study
    for sp in HOT_TO_COOL:
        per_sub = sum(h["photons_per_subaperture_per_s"][sp].values())
        assert h["photons_per_pixel_per_s_at_10mag"][sp] == pytest.approx(per_sub * 0.4 / 0.25 / 4, rel=1e-12)
    # a K0V dwarf at V = 10 gives ~18.3k photons/pixel/s (docs/photometry.md), the paper's "about 20k"
    assert h["photons_per_pixel_per_s_at_10mag"]["K0V"] == pytest.approx(20e3, rel=0.10)


def test_nd_magnitude_is_where_the_rate_meets_the_cap(study):
    _, h, _ = study
    cap = h["count_rate_cap_photons_per_pixel_per_s"]
    assert cap == 5000.0  # MEC, Walter et al. (2019), quoted by the paper
    for sp in HOT_TO_COOL:
        rate = h["photons_per_pixel_per_s_at_10mag"][sp]
        # N(m) = N(10) 10^(-0.4 (m - 10)) = cap  <=>  m = 10 + 2.5 log10(N(10) / cap)
        assert h["nd_magnitude_V"][sp] == pytest.approx(10 + 2.5 * math.log10(rate / cap), abs=1e-9)
    # redder stars are brighter in Z..H at the same V, so they need the filter from fainter V
    nd = [h["nd_magnitude_V"][t] for t in HOT_TO_COOL]
    assert all(a < b for a, b in zip(nd, nd[1:]))
    # in J (inside Z..H) the threshold hardly depends on the type; in V it spans > 4 mag
    j = h["nd_magnitude_by_band"]["J"]
    assert max(j.values()) - min(j.values()) < 0.25
    assert max(nd) - min(nd) > 4.0
    # detected counts with MEC's QE (0.3): the filter is needed from 2.5 log10(0.3) = 1.31 mag brighter
    for sp in HOT_TO_COOL:
        assert h["nd_magnitude_V_mec_qe"][sp] == pytest.approx(h["nd_magnitude_V"][sp] + 2.5 * math.log10(0.3), abs=1e-9)


def test_judges_on_the_study(study):
    _, h, _ = study
    claims = load_claims()
    v1 = claims["H1"].judge({"flux_gain": h})
    assert v1.status == "reproduced"
    v2 = claims["H2"].judge({"flux_gain": h})
    # K dwarfs match the paper at V = 10 (K0V 18.3k, K5V reaches the cap at V = 12.1); M dwarfs give 64k+
    assert v2.status == "partly"
    assert any("K dwarfs only" in n for n in v2.notes)


def _h1(gains):
    return {"flux_gain": {"spectral_types": list(gains), "flux_gain_zyjh_over_h": dict(gains)}}


def test_judge_h1_on_hand_made_headlines():
    judge = load_claims()["H1"].judge
    paper_like = {"A0V": 4.5, "G2V": 3.2, "K5V": 2.5, "M5V": 2.0}
    assert judge(_h1(paper_like)).status == "reproduced"
    # opposite direction (cool stars gaining most), same range: only the range holds
    reversed_order = dict(zip(paper_like, reversed(list(paper_like.values()))))
    assert judge(_h1(reversed_order)).status == "partly"
    # right order, range 2.6-3.3: the low end is 30% above 2.0
    assert judge(_h1({"A0V": 3.3, "G2V": 3.0, "K5V": 2.8, "M5V": 2.6})).status == "partly"
    assert judge(_h1({"A0V": 2.6, "G2V": 2.8, "K5V": 3.0, "M5V": 3.3})).status == "not reproduced"


def _h2(rates, nds):
    return {"flux_gain": {"magnitude_band": "V", "photons_per_pixel_per_s_at_10mag": rates, "nd_magnitude_V": nds}}


def test_judge_h2_on_hand_made_headlines():
    judge = load_claims()["H2"].judge
    assert judge(_h2({"K0V": 20e3, "M0V": 21e3}, {"K0V": 11.9, "M0V": 12.1})).status == "reproduced"
    assert judge(_h2({"K0V": 20e3, "M0V": 60e3}, {"K0V": 11.9, "M0V": 12.8})).status == "partly"
    # the rate matches but not the ND threshold (13.5 is not "~12th magnitude")
    assert judge(_h2({"K0V": 20e3, "M0V": 60e3}, {"K0V": 13.5, "M0V": 14.0})).status == "not reproduced"
    assert judge(_h2({"K0V": 5e3, "M0V": 6e3}, {"K0V": 12.0, "M0V": 12.0})).status == "not reproduced"


def test_task_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"^task\.magnitude: unknown parameter"):
        flux_task(None, {"spectral_type": "G2V", "magnitude": 10})
    with pytest.raises(ValueError, match=r"^task\.spectral_type: required"):
        flux_task(None, {})
    with pytest.raises(ValueError, match=r"^source\.spectral_type: unknown spectral type 'X9V'"):
        flux_task(None, {"spectral_type": "X9V"})
