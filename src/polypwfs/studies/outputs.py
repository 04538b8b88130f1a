"""What every chromatic-optics study writes: ``results.nc``, ``figure.png``, ``headline.json``.

The physics of each study is a function returning an ``xarray.Dataset`` and a headline dict;
this module only writes them (atomically, :mod:`polypwfs.io`), so a sweep engine can call the
same functions per case and gather the Datasets itself.
"""

from __future__ import annotations

from pathlib import Path

import xarray as xr

from ..io import atomic_path, save_dataset, write_json

__all__ = ["write_study"]


def write_study(out: str | Path, dataset: xr.Dataset, headline: dict, figure) -> dict:
    """Write ``results.nc``, ``figure.png`` and ``headline.json`` into ``out``; return the headline."""
    out = Path(out)
    save_dataset(dataset, out / "results.nc")
    with atomic_path(out / "figure.png") as tmp:
        figure.savefig(tmp, dpi=110, format="png")
    import matplotlib.pyplot as plt

    plt.close(figure)
    write_json(out / "headline.json", headline)
    return headline
