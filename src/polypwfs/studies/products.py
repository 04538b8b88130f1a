"""What a study beyond the paper leaves in its folder: ``results.nc``, ``figure.png``, ``headline.json``.

The physics and analysis of such a study are a function ``analyse(...) -> (Dataset, headline)``
of arrays and configurations; :func:`write_products` writes its three products atomically and
:func:`load_headline` lets a re-run skip a study that is already done (the resumable unit is the
whole study: each is a few minutes at full size).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import xarray as xr

from ..io import atomic_path, save_dataset, write_json

__all__ = ["write_products", "load_headline", "run_study", "PRODUCTS"]

PRODUCTS = ("results.nc", "figure.png", "headline.json")


def write_products(out: str | Path, dataset: xr.Dataset, headline: dict, figure) -> dict:
    """Write ``results.nc``, ``figure.png`` (then closes the figure) and ``headline.json``.

    ``headline.json`` is written last, so its presence marks a complete study.
    """
    import matplotlib.pyplot as plt

    out = Path(out)
    save_dataset(dataset, out / "results.nc")
    with atomic_path(out / "figure.png") as tmp:
        figure.savefig(tmp, dpi=110, format="png")
    plt.close(figure)
    write_json(out / "headline.json", headline)
    return headline


def load_headline(out: str | Path) -> dict | None:
    """The headline of a completed study in ``out``, or None if any product is missing."""
    out = Path(out)
    if all((out / name).exists() for name in PRODUCTS):
        return json.loads((out / "headline.json").read_text())
    return None


def run_study(
    out: str | Path,
    name: str,
    analyse: Callable[[], tuple[xr.Dataset, dict]],
    plot: Callable[[xr.Dataset], object],
    progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Run ``analyse()`` unless ``out`` already holds the study, write its products, return the headline."""
    done = load_headline(out)
    if done is not None:
        return done
    if progress:
        progress(name, 0, 1)
    dataset, headline = analyse()
    write_products(out, dataset, headline, plot(dataset))
    if progress:
        progress(name, 1, 1)
    return headline
