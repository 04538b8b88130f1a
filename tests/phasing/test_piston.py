"""Segment piston: the +-lambda/2 wrap of one band and the multi-band capture range (issue #10.6)."""

import numpy as np
import pytest

from polypwfs.phasing.estimator import PistonEstimator, SegmentPistonModel, segment_piston_opd
from polypwfs.studies.segment_phasing import SEGMENT, _system, keck_phasing_sensor


@pytest.fixture(scope="module")
def phasing():
    cfg = _system("ci")[0]
    sensor, labels = keck_phasing_sensor(cfg)
    model = SegmentPistonModel.calibrate(sensor, labels, [SEGMENT])
    return sensor, labels, model


def _frames(sensor, labels, n_seg, pistons):
    p = np.zeros((len(pistons), n_seg))
    p[:, SEGMENT] = pistons
    return sensor.expected_frames(segment_piston_opd(labels, p).astype(np.float32))[..., sensor.signal.valid]


def test_segment_labels_cover_the_keck_pupil(phasing):
    sensor, labels, _ = phasing
    assert labels.max() == 35 and set(np.unique(labels)) == set(range(-1, 36))
    # every open pixel belongs to a segment
    assert np.all(labels[sensor.pyramid.pupil > 0.5] >= 0)


def test_single_band_wraps_at_half_wavelength(phasing):
    sensor, labels, model = phasing
    h = PistonEstimator(model, ["H"], reference_segment=SEGMENT)
    lam = model.wavelengths[model.band_names.index("H")]
    # one wavelength per band: chi2 exactly periodic in lambda -> window lambda/2
    assert h.window == pytest.approx(lam / 2, rel=0.01)
    true = np.array([0.3, -0.3, 0.6, -0.6, 0.9]) * lam
    est = np.array([h.estimate(f, [SEGMENT])[0] for f in _frames(sensor, labels, model.n_segments, true)])
    wrapped = true - lam * np.round(true / lam)  # analytic: wrap into (-lambda/2, lambda/2]
    assert np.allclose(est, wrapped, atol=10e-9)
    assert abs(est[2] - true[2]) == pytest.approx(lam, rel=0.01)  # 0.6 lambda reads as -0.4 lambda


def test_four_bands_do_not_wrap_within_their_range(phasing):
    sensor, labels, model = phasing
    four = PistonEstimator(model, ["Z", "Y", "J", "H"], reference_segment=SEGMENT)
    assert four.window >= 2e-6  # the goal: unambiguous over +-2 um
    true = np.array([-2.0, -1.3, -0.82, 0.82, 1.0, 1.7, 2.0]) * 1e-6  # beyond H's +-0.82 um
    est = np.array([four.estimate(f, [SEGMENT])[0] for f in _frames(sensor, labels, model.n_segments, true)])
    assert np.allclose(est, true, atol=10e-9)


def test_four_bands_are_no_noisier_than_h_at_small_pistons(phasing):
    sensor, labels, model = phasing
    rng = np.random.default_rng(5)
    mean = _frames(sensor, labels, model.n_segments, np.array([0.1e-6]))[0]
    noisy = rng.poisson(np.broadcast_to(mean, (15,) + mean.shape)).astype(float)
    err = {}
    for bands in (["H"], ["Z", "Y", "J", "H"]):
        e = PistonEstimator(model, bands, reference_segment=SEGMENT)
        err[len(bands)] = np.sqrt(np.mean([(e.estimate(f, [SEGMENT])[0] - 0.1e-6) ** 2 for f in noisy]))
    assert err[4] < err[1]


def test_several_segments_with_refinement():
    # segments 8 and 3 are neighbours (1.559 m apart, polypwfs.optics.pupil.keck_segment_centres);
    # 20 and 30 are far from both
    cfg = _system("ci")[0]
    sensor, labels = keck_phasing_sensor(cfg)
    segs = np.array([8, 3, 20, 30])
    model = SegmentPistonModel.calibrate(sensor, labels, segs)
    est = PistonEstimator(model, ["Z", "Y", "J", "H"], reference_segment=8)
    p = np.zeros(36)
    p[segs] = np.random.default_rng(1).uniform(-2e-6, 2e-6, segs.size)
    frames = sensor.expected_frames(segment_piston_opd(labels, p).astype(np.float32))[:, sensor.signal.valid]
    coarse = est.estimate(frames, segs)
    # separable model: right lobe everywhere (no alias: errors far below the 5 um alias distance),
    # tens of nm on the neighbours from the neglected cross terms
    assert np.all(np.abs(coarse - p[segs]) < 0.3e-6)
    fine = est.refine(sensor, labels, frames, coarse, segs)
    assert np.all(np.abs(fine - p[segs]) < 1e-9)


def test_bad_inputs_name_the_field(phasing):
    sensor, labels, model = phasing
    with pytest.raises(ValueError, match="labels"):
        SegmentPistonModel.calibrate(sensor, labels[:-1], [SEGMENT])
    with pytest.raises(ValueError, match="segments"):
        SegmentPistonModel.calibrate(sensor, labels, [36])
    with pytest.raises(ValueError, match="bands"):
        PistonEstimator(model, ["K"])
