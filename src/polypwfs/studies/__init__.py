"""Studies: one module per figure or table of the paper, registered by name.

Each study is a function ``study(out: Path, *, size: str = "full", progress=None) -> dict``
that writes one JSON file per case into ``out`` (atomically) and skips cases already there, so an
interrupted study resumes where it stopped; it returns the table of results. ``size="ci"`` runs
the same protocol on the small ``demo`` system so the test suite can exercise it in seconds.

Run from the command line: ``polypwfs study NAME --out DIR [--size ci|full]``.
"""

from __future__ import annotations

from typing import Callable

__all__ = ["STUDIES", "register", "get_study"]

STUDIES: dict[str, Callable] = {}


def register(name: str):
    """Decorator adding a study to :data:`STUDIES`."""

    def deco(fn: Callable) -> Callable:
        STUDIES[name] = fn
        return fn

    return deco


def get_study(name: str) -> Callable:
    """A registered study by name (imports the study modules on first use)."""
    from . import band_loops, og_band_edges, og_tracking  # noqa: F401  (registration side effect)
    from . import adc_feedback, adc_residual, flattened_pyramid, pupil_dispersion  # noqa: F401
    from . import ncpa, segment_phasing, star_colour  # noqa: F401

    if name not in STUDIES:
        raise ValueError(f"study: unknown study {name!r} (available: {', '.join(sorted(STUDIES))})")
    return STUDIES[name]
