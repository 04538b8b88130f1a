"""The paper's Case-1 table: colour bands resolvable between 800 and 1800 nm with R0 = 19 (H14).

Sec. "Colour bands distribution", Table ``tab:Case_1``: six bands (centre, start, end in nm) for
an MKID array with MEC's energy resolution R0 = 19. Per case :func:`case1_task` builds the bands
with :func:`polypwfs.spectral.bands.bands_from_resolution` (centres one FWHM
Delta lambda = lambda^2 / (R0 lambda0) apart, edges halfway between centres; docs/bands.md) for
one reference wavelength lambda0 of R0 (axis ``task.lambda0_nm``): 410 nm, the package's
convention (``DEFAULT_LAMBDA0_M``, the one colour case 1 uses), and 400 nm, the wavelength at
which the paper's text quotes MKID resolutions. The analysis compares every edge and centre with
the printed table.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..spectral.bands import DEFAULT_LAMBDA0_M, bands_from_resolution
from ..spectral.cases import CASE1_R0, CASE1_RANGE_M
from .claims import Verdict, claim

__all__ = ["case1_task", "analyse", "plot", "judge_h14", "PAPER_CASE1_NM", "MAX_BANDS"]

PAPER_CASE1_NM = ((842.0, 800.0, 887.0), (933.0, 887.0, 988.0), (1044.0, 988.0, 1113.0),
                  (1183.0, 1113.0, 1272.0), (1361.0, 1272.0, 1479.0), (1598.0, 1479.0, 1760.0))
"""The paper's Table ``tab:Case_1`` as printed: (centre, start, end) [nm] of bands 1-6."""

MAX_BANDS = 16
"""Length of the band arrays of a case (NaN past the last band): cases with different band counts
must share one shape in ``results.nc``."""


def case1_task(cfg, params: dict) -> dict:
    """Case-1 bands for ``params["lambda0_nm"]`` (reference wavelength of R0 = 19) over 800-1800 nm.

    ``cfg`` is not used. Returns ``n_bands`` and ``band_start_nm``, ``band_centre_nm``,
    ``band_end_nm`` (band_index,) of length :data:`MAX_BANDS` [nm], NaN past the last band.
    """
    unknown = sorted(set(params) - {"lambda0_nm"})
    if unknown:
        raise ValueError(f"task.{unknown[0]}: unknown parameter of case1_bands (allowed: task.lambda0_nm)")
    lam0 = params.get("lambda0_nm", DEFAULT_LAMBDA0_M * 1e9)
    if isinstance(lam0, bool) or not isinstance(lam0, (int, float)) or not 100 <= lam0 <= 2000:
        raise ValueError(f"task.lambda0_nm: must be a wavelength in [100, 2000] nm (got {lam0!r})")
    bands = bands_from_resolution(CASE1_R0, *CASE1_RANGE_M, alpha=1.0, lambda0_m=float(lam0) * 1e-9)
    if len(bands) > MAX_BANDS:
        raise ValueError(f"task.lambda0_nm: {lam0} nm gives {len(bands)} bands, more than {MAX_BANDS}")
    table = np.full((3, MAX_BANDS), np.nan)
    table[:, : len(bands)] = np.array([[b.start_m, b.centre_m, b.end_m] for b in bands]).T * 1e9
    idx = {"band_index": np.arange(1, MAX_BANDS + 1)}
    out = {"n_bands": len(bands)}
    for name, row in zip(("band_start_nm", "band_centre_nm", "band_end_nm"), table):
        out[name] = xr.DataArray(row, dims=["band_index"], coords=idx, attrs={"units": "nm"})
    return out


def _bands(r: xr.Dataset, lam0: float) -> np.ndarray:
    """(n_band, 3) centre, start, end [nm] of one case."""
    c = r.sel(task_lambda0_nm=lam0)
    n = int(c["n_bands"])
    return np.stack([c[k].values[:n] for k in ("band_centre_nm", "band_start_nm", "band_end_nm")], axis=1)


def _comparison(ours: np.ndarray) -> dict:
    paper = np.array(PAPER_CASE1_NM)
    n = min(len(ours), len(paper))
    d = ours[:n] - paper[:n]
    rel = d / paper[:n]
    bands = []
    for i, (centre, start, end) in enumerate(ours):
        row = {"band": i + 1, "centre_nm": float(centre), "start_nm": float(start), "end_nm": float(end)}
        if i < len(paper):
            row.update(paper_centre_nm=float(paper[i, 0]), paper_start_nm=float(paper[i, 1]), paper_end_nm=float(paper[i, 2]))
        bands.append(row)
    return {
        "n_bands": int(len(ours)),
        "bands": bands,
        "max_edge_deviation_nm": float(np.max(np.abs(d[:, 1:]))),
        "max_centre_deviation_nm": float(np.max(np.abs(d[:, 0]))),
        "max_edge_deviation_percent": float(100 * np.max(np.abs(rel[:, 1:]))),
        "max_centre_deviation_percent": float(100 * np.max(np.abs(rel[:, 0]))),
    }


def analyse(results: xr.Dataset) -> dict:
    """The headline: each band's edges and centre, ours and the paper's, and the largest deviations,
    for the package's lambda0 = 410 nm (top level) and for every swept lambda0 (``by_lambda0_nm``)."""
    r = results.sel(repeat=0)
    lams = [float(v) for v in r["task_lambda0_nm"].values]
    by = {f"{lam:g}": _comparison(_bands(r, lam)) for lam in lams}
    main = f"{DEFAULT_LAMBDA0_M * 1e9:g}" if f"{DEFAULT_LAMBDA0_M * 1e9:g}" in by else f"{lams[0]:g}"
    return {"R0": CASE1_R0, "lambda0_nm": float(main), "range_nm": [x * 1e9 for x in CASE1_RANGE_M],
            "n_bands_paper": len(PAPER_CASE1_NM), **by[main], "by_lambda0_nm": by}


def plot(results: xr.Dataset):
    """The bands on the wavelength axis: the paper's table and ours for every lambda0 (edges as ticks,
    centres as dots)."""
    import matplotlib.pyplot as plt

    r = results.sel(repeat=0)
    rows = [("paper (Table Case 1)", np.array(PAPER_CASE1_NM))]
    rows += [(f"ours, R0 = {CASE1_R0:g} at {float(lam):g} nm", _bands(r, float(lam))) for lam in r["task_lambda0_nm"].values]
    fig, ax = plt.subplots(figsize=(10, 1.2 + 0.7 * len(rows)))
    for y, (label, table) in enumerate(rows):
        for k, (centre, start, end) in enumerate(table):
            ax.barh(y, end - start, left=start, height=0.6, color=f"C{k % 10}", alpha=0.55, edgecolor="k")
            ax.plot(centre, y, "k.", ms=6)
            if y == 0:
                ax.text(centre, y + 0.38, f"B{k + 1}", ha="center", fontsize=8)
    ax.set_yticks(range(len(rows)), [label for label, _ in rows])
    ax.invert_yaxis()
    ax.set_xlim(CASE1_RANGE_M[0] * 1e9 - 20, CASE1_RANGE_M[1] * 1e9 + 20)
    ax.axvline(CASE1_RANGE_M[1] * 1e9, color="k", ls=":", lw=1)
    ax.set(xlabel="wavelength [nm]", title="Case 1: bands resolvable with R0 = 19, 800-1800 nm (dots: centres)")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- claim
EDGE_TOLERANCE = 0.015
"""Reproduced: every edge and centre within 1.5% of the printed table (the band-edge requirement of
docs/bands.md, about a tenth of a band's width)."""

LOOSE_TOLERANCE = 0.05
"""Partly: within 5% (half a band's width: every band still overlaps its printed counterpart mostly)."""


@claim("H14", studies=("case1_bands",),
       paper="Colour bands from R0 = 19 between 800 and 1800 nm as in the paper's Case-1 table "
             "(case1_bands.csv: six bands, 800-887 ... 1479-1760 nm)",
       thresholds="reproduced: the same number of bands (6) and every edge and centre within 1.5% of the printed "
                  "table; partly: the same number of bands within 5%; otherwise not reproduced")
def judge_h14(headlines: dict[str, dict]) -> Verdict:
    h = headlines["case1_bands"]
    n, n_paper = int(h["n_bands"]), int(h.get("n_bands_paper", len(PAPER_CASE1_NM)))
    worst = max(float(h["max_edge_deviation_percent"]), float(h["max_centre_deviation_percent"])) / 100
    numbers = {"n_bands": n, "n_bands_paper": n_paper, "lambda0_nm": h.get("lambda0_nm"),
               "max_edge_deviation_nm": h["max_edge_deviation_nm"],
               "max_centre_deviation_nm": h["max_centre_deviation_nm"],
               "max_deviation_percent": 100 * worst}
    notes = [f"{n} bands (paper {n_paper}); edges within {h['max_edge_deviation_nm']:.1f} nm, centres within "
             f"{h['max_centre_deviation_nm']:.1f} nm ({100 * worst:.2f}%), lambda0 = {h.get('lambda0_nm', 0):g} nm"]
    for lam, other in sorted(h.get("by_lambda0_nm", {}).items()):
        if float(lam) != float(h.get("lambda0_nm", -1)):
            notes.append(f"with lambda0 = {lam} nm: {other['n_bands']} bands, edges within "
                         f"{other['max_edge_deviation_nm']:.1f} nm")
    if n == n_paper and worst <= EDGE_TOLERANCE:
        status = "reproduced"
    elif n == n_paper and worst <= LOOSE_TOLERANCE:
        status = "partly"
    else:
        status = "not reproduced"
    return Verdict(status, numbers, notes)
