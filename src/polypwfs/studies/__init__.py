"""Studies: one per figure or table of the paper, each a sweep spec plus its analysis.

A study ships its spec as ``specs/NAME.yaml`` (the paper's system) and ``specs/NAME.ci.yaml``
(the same protocol on the small ``demo`` system, which the test suite runs in seconds), and an
``analyse(results) -> dict`` turning the sweep's ``results.nc`` into the study's table. The
sweep engine gives every study scale-out (``--workers``, ``--scheduler``), calibration reuse
and resume for free.

Run from the command line: ``polypwfs study NAME --out DIR [--size ci|full] [--workers N |
--scheduler ADDRESS]``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable

import yaml

__all__ = ["Study", "STUDIES", "get_study", "list_studies"]

STUDIES: dict[str, str] = {
    "band_loops": "K-band Strehl of single-band Z, H and polychromatic ZYJH loops at r0 = 8, 16 cm",
    "og_tracking": "r0 tracking and Strehl with/without OG compensation, colour cases 2 and 4",
    "og_band_edges": "band-edge optical-gain table (H13), one modulation angle vs 3 lambda/D everywhere",
}
"""Study name -> one-line description (each lives in ``polypwfs.studies.<name>``)."""


@dataclass(frozen=True)
class Study:
    """A shipped sweep spec and the analysis of its results."""

    name: str
    analyse: Callable

    def spec(self, size: str = "full") -> dict:
        """The study's spec as a mapping (``size``: ``"full"`` or ``"ci"``)."""
        suffix = ".yaml" if size == "full" else ".ci.yaml"
        text = (resources.files("polypwfs.studies") / "specs" / f"{self.name}{suffix}").read_text()
        return yaml.safe_load(text)

    def run(self, out: str | Path, *, size: str = "full", client=None, workers=None, scheduler=None, cache=None, progress=None):
        """Run the sweep into ``out`` and analyse it; returns ``(table, results)``."""
        from ..sweep import run_sweep

        results = run_sweep(self.spec(size), out, client, workers=workers, scheduler=scheduler, cache=cache, progress=progress)
        return self.analyse(results), results

    def __call__(self, out: str | Path, *, size: str = "full", **kwargs) -> dict:
        """Run and return the study's table."""
        return self.run(out, size=size, **kwargs)[0]


def list_studies() -> dict[str, str]:
    """Registered studies and their descriptions."""
    return dict(STUDIES)


def get_study(name: str) -> Study:
    """A study by name."""
    if name not in STUDIES:
        raise ValueError(f"study: unknown study {name!r} (available: {', '.join(sorted(STUDIES))})")
    module = importlib.import_module(f"{__name__}.{name}")
    return Study(name, module.analyse)
