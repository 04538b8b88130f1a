"""Our pyramid against OOPAO (and HCIPy) at a small configuration (docs/peers.md).

64 x 64 pupil, 16 px per pupil image, 4 px gap, Z+Y+J+H, modulation 3 lambda_Z/D, KL modes of a
17 x 17 DM. The comparison machinery is that of ``benchmarks/pwfs_vs_peers.py`` (one
implementation for the test and the benchmark). Skipped without the ``peers`` extra.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.peers

_BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "pwfs_vs_peers.py"


def _load_benchmark():
    # the module sets OOPAO's precision and backend before OOPAO is first imported
    spec = importlib.util.spec_from_file_location("pwfs_vs_peers", _BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


peers = _load_benchmark()
pytest.importorskip("OOPAO")

SMALL = peers.Setup(
    resolution=64,
    n_pixels=16,
    n_actuators=17,
    im_modes=(0, 1, 2, 3, 5, 7, 10, 14, 20, 30, 45, 70, 100, 150),
    linearity_amplitudes=tuple(np.linspace(-400e-9, 400e-9, 9)),
)


def _has_hcipy() -> bool:
    return importlib.util.find_spec("hcipy") is not None


@pytest.fixture(scope="module")
def codes():
    return peers.build(SMALL, with_hcipy=_has_hcipy())


@pytest.fixture(scope="module")
def modes(codes):
    return peers.kl_maps(SMALL, codes.pupil).astype(np.float32)


@pytest.fixture(scope="module")
def agreement(codes, modes):
    return peers.measure_agreement(codes, SMALL, modes)


def test_layout_is_exact_without_modulation(agreement):
    """Without modulation both codes compute the same sums: ours(OPD) = swap(OOPAO(-OPD))."""
    expected = peers.Layout((3, 2, 1, 0), 0, -1)
    assert agreement["layout_oopao"] == expected
    assert agreement["layout_oopao_mod0_max_rel_diff"] < 1e-4  # single precision on both sides
    assert agreement["layout_oopao_modulated"] == expected


def test_interaction_matrices_correlate(agreement):
    """Matched focal grid: every IM column correlates >= 0.95 with OOPAO's, at every band."""
    corr = agreement["oopao_matched"]["corr"]  # (n_band, n_mode)
    assert corr.min() >= 0.95, np.round(corr, 3)
    assert np.median(corr) >= 0.99


def test_linearity_agrees(agreement):
    """KL mode 30, -400..400 nm rms: the curves agree within 5% of their peak at every band."""
    rel = agreement["oopao_matched"]["linearity_rel"]
    assert max(rel) <= 0.05, rel


def test_default_field_stop_agrees_at_the_reference_band(agreement):
    """Our default stop (+-16 lambda/D at Z here, narrower in lambda/D at longer wavelengths)
    keeps the agreement at Z; at H (+-8.6 lambda/D) the linearity drifts (docs/peers.md)."""
    d = agreement["oopao_default"]
    assert d["corr"][0].min() >= 0.95
    assert d["linearity_rel"][0] <= 0.05
    assert d["linearity_rel"][-1] > agreement["oopao_matched"]["linearity_rel"][-1]


def test_tiptilt_sensitivity_matches(agreement):
    """Regression test of the modulation: whole-sample mask shifts + fractional pupil tilts
    (a sub-sample mask shift biased the tilts by 2-16%, docs/peers.md)."""
    ratio = agreement["oopao_matched"]["norm_ratio"][:, :2]  # KL 0, 1: the tilts
    np.testing.assert_allclose(ratio, 1.0, atol=0.05)


def test_hcipy_agrees(agreement):
    pytest.importorskip("hcipy")
    corr = agreement["hcipy_matched"]["corr"]
    assert corr.min() >= 0.95, np.round(corr, 3)
    assert agreement["oopao_vs_hcipy_corr"].min() >= 0.95


def test_the_checks_catch_a_wrong_modulation(codes, modes, agreement):
    """The agreement checks can fail: a matched sensor whose modulation radius is 10% too large
    (as a wrong radius convention or a broken modulation would give) misses OOPAO's tilt
    sensitivity by more than the 5% that test_tiptilt_sensitivity_matches allows (the tilt
    response of a modulated pyramid scales as ~1/r_mod)."""
    lam = SMALL.wavelengths
    wrong = [
        peers.Pyramid(codes.pupil, lam[i : i + 1], n_pixels=SMALL.n_pixels, pupil_separation=SMALL.gap,
                      modulation=1.1 * SMALL.modulation_radii[i] * SMALL.oopao_modulation_factor,
                      samples_per_pixel=SMALL.samples_matched, precision="single")
        for i in range(len(lam))
    ]
    mine = peers._ours_measurements(wrong, modes, agreement["linearity_opds"], SMALL.calibration_amplitude)
    result = peers.compare(SMALL, mine, agreement["oopao_measurements"], agreement["layout_oopao"])
    assert np.abs(result["norm_ratio"][:, :2] - 1.0).max() > 0.05
