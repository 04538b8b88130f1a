"""Segment phasing with the polychromatic PWFS: piston estimation beyond +-lambda/2 (Keck pupil)."""

from .estimator import PistonEstimator, SegmentPistonModel, segment_piston_opd

__all__ = ["PistonEstimator", "SegmentPistonModel", "segment_piston_opd"]
