"""The paper's band-edge table (H13): which definition of "the rms error in optical gain
estimation when measured at the minimum or maximum wavelength of each colour band" reproduces it.

The paper (Sec. "Colour bands distribution", Table ``tab:rms_og_colours``) gives, for Z, Y, J, H
at r0 = 8 and 16 cm, "the rms error between the optical gains computed at the central wavelength
of each colour band and those computed at the edges", fitting-error PSF, convolutional model,
the parameters of its Table ``tab:params``. It does not say how the error is normalised, which
band edges and centres it uses, which correction band its fitting-error PSF has, or whether the
modulation is one angle or 3 lambda/D at each wavelength. This study computes every combination:

* sensor (task axis ``task.modulation``): ``fixed_angle`` (the engine's polychromatic sensor, one
  modulation angle, 3 lambda/D at the sensor's reference wavelength) or ``per_wavelength``
  (3 lambda/D at every wavelength, as the paper's OG figures: "a modulation of 3 lambda/D for
  each wavelength");
* correction band of the fitting-error PSF (task axis ``task.correction``): ``modes`` (the disc
  of the controlled modes) or ``dm`` (the DM's square band), :func:`~polypwfs.optical_gain.lut.correction_band`;
* band set (:data:`BAND_SETS`, output dim ``band_set``): ``standard`` (UKIRT/MKO edges, catalogue
  centres), ``midpoint`` (the same edges, centre halfway), ``contiguous`` (bins tiling the light
from 800 nm: each band's lower edge is the previous band's upper edge) and ``wide`` (the contiguous bands
  of the paper's flux figure, 800-950, 950-1120, 1120-1350, 1450-1800 nm, centre halfway);
* error (dim ``error_kind``): ``absolute`` ``g(c) - g(e)`` or ``relative`` ``(g(c) - g(e)) / g(c)``;
* weighting of the rms over modes (dim ``weighting``): ``uniform`` or ``variance`` (each mode
  weighted by its turbulent variance, the KL basis's ``variances``: the rms of the wavefront
  error that the gain error makes, relative to the turbulence's).

With modes ``i = 1..M`` and weights ``w_i`` the table entry of band ``b``, edge ``e`` is::

    rms(b, e) = sqrt( sum_i w_i d_i^2 / sum_i w_i ),  d_i = g_i(c_b) - g_i(e_b)   [absolute]
                                                      d_i = 1 - g_i(e_b) / g_i(c_b) [relative]

A variant is one value of the five axes, named ``"modulation/correction/band_set/error/weighting"``.
:func:`analyse` ranks them by the largest ``|ln(ours / paper)|`` over the 16 entries and gives
each one's ratios and its lower/upper-edge asymmetry ``rms(min) / rms(max)`` (paper: 2.3-2.7).

Per-wavelength modulation is self-similar: a sensor modulated at 3 lambda/D with the field stop
and sampling in lambda/D at its own wavelength sees, at wavelength ``lambda``, the fitting-error
PSF of ``r0 (lambda / lambda_ref)^(6/5)`` at ``lambda_ref`` (the phase scales as 1/lambda, r0 as
lambda^(6/5); the correction band and L0 are the same in lambda/D units). ``per_wavelength``
therefore builds one model at ``lambda_ref`` (the Z band's centre) and evaluates all wavelengths
as scaled r0 in one batch (:func:`per_wavelength_gains`; tested against one model per wavelength).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

from ..optical_gain.lut import FittingErrorGains
from ..optics.dm import DeformableMirror
from ..optics.modes import kl_basis
from ..optics.pupil import pupil_from_config
from ..spectral.bands import get_band
from .claims import Verdict, claim

__all__ = [
    "R0S", "EDGES", "BANDS", "BAND_SETS", "ERRORS", "WEIGHTINGS", "MODULATIONS", "CORRECTIONS", "PAPER",
    "band_edge_wavelengths", "per_wavelength_gains", "edge_errors", "band_edge_task", "variant_table",
    "analyse", "plot", "judge_h13",
]

R0S = (0.08, 0.16)
"""Fried parameters of the paper's table [m, at 500 nm]."""
EDGES = ("min", "max")
BANDS = ("Z", "Y", "J", "H")
MODULATIONS = ("fixed_angle", "per_wavelength")
CORRECTIONS = ("modes", "dm")
ERRORS = ("absolute", "relative")
WEIGHTINGS = ("uniform", "variance")


def _standard(centre: str) -> dict[str, tuple[float, float, float]]:
    out = {}
    for name in BANDS:
        b = get_band(name)
        c = b.centre_m if centre == "catalogue" else 0.5 * (b.start_m + b.end_m)
        out[name] = (b.start_m, c, b.end_m)
    return out


_WIDE_NM = {"Z": (800.0, 950.0), "Y": (950.0, 1120.0), "J": (1120.0, 1350.0), "H": (1450.0, 1800.0)}
def _contiguous() -> dict[str, tuple[float, float, float]]:
    out, low = {}, CONTIGUOUS_START_M
    for name in BANDS:
        b = get_band(name)
        out[name] = (low, b.centre_m, b.end_m)
        low = b.end_m
    return out


CONTIGUOUS_START_M = 800e-9
"""Short end of the PWFS's light (the paper: "800 to 1800 nm available to the PWFS") [m]."""

BAND_SETS: dict[str, dict[str, tuple[float, float, float]]] = {
    "standard": _standard("catalogue"),
    "midpoint": _standard("midpoint"),
    "contiguous": _contiguous(),
    "wide": {k: (a * 1e-9, 0.5 * (a + b) * 1e-9, b * 1e-9) for k, (a, b) in _WIDE_NM.items()},
}
"""``{band_set: {band: (min, centre, max) [m]}}``. ``standard``: UKIRT WFCAM Z, Y and MKO J, H
half-maximum edges with the catalogue centres (:data:`~polypwfs.spectral.bands.STANDARD_BANDS`);
``midpoint``: the same edges, centre halfway between them; ``contiguous``: colour bins that tile
the sensor's light from 800 nm, each band from the previous band's upper edge to its own upper
edge (Z 800-925, Y 925-1070, J 1070-1330, H 1330-1780 nm), catalogue centres; ``wide``: the contiguous bands of the
paper's flux figure (read off Fig. ``fig:Flux``: 800-950, 950-1120, 1120-1350, 1450-1800 nm),
centre halfway."""

PAPER = {
    ("Z", 0.08, "min"): 0.1261, ("Z", 0.08, "max"): 0.0548, ("Z", 0.16, "min"): 0.0579, ("Z", 0.16, "max"): 0.0239,
    ("Y", 0.08, "min"): 0.0954, ("Y", 0.08, "max"): 0.0418, ("Y", 0.16, "min"): 0.0402, ("Y", 0.16, "max"): 0.0170,
    ("J", 0.08, "min"): 0.0873, ("J", 0.08, "max"): 0.0372, ("J", 0.16, "min"): 0.0341, ("J", 0.16, "max"): 0.0141,
    ("H", 0.08, "min"): 0.0749, ("H", 0.08, "max"): 0.0287, ("H", 0.16, "min"): 0.0267, ("H", 0.16, "max"): 0.0100,
}
"""The paper's Table ``tab:rms_og_colours`` ``{(band, r0 [m], edge): rms}`` (copy of
shared/reference/og_band_edge_rms.csv; tests/data/og_band_edge_rms.csv guards the transcription)."""


def band_edge_wavelengths() -> np.ndarray:
    """Every edge and centre of :data:`BAND_SETS`, sorted and unique [m], shape (n_wavelength,)."""
    w = np.array([x for s in BAND_SETS.values() for t in s.values() for x in t])
    return np.unique(np.round(w, 12))


def per_wavelength_gains(cfg, wavelengths, r0, *, basis, correction="modes", reference=None) -> np.ndarray:
    """Gains of a sensor modulated at ``pyramid.modulation`` lambda/D at every wavelength.

    Self-similarity (module docstring): ``g(lambda, r0) = g_ref(r0 (lambda / lambda_ref)^(6/5))``
    with one model at ``lambda_ref`` (default the shortest wavelength). Requires the field stop
    to be given in lambda/D (``pyramid.field_stop``, at the modulation wavelength: the default).

    Returns
    -------
    ndarray, shape (n_r0, n_wavelength, n_mode)
    """
    wavelengths = np.asarray(wavelengths, float)
    r0 = np.asarray(r0, float)
    ref = float(wavelengths.min() if reference is None else reference)
    model = FittingErrorGains(cfg.updated(**{"pyramid.modulation_wavelength": ref}), [ref], basis=basis, correction=correction)
    scaled = r0[:, None] * (wavelengths[None, :] / ref) ** 1.2  # (n_r0, n_wavelength)
    flat = scaled.ravel()
    order = np.argsort(flat)
    g = np.empty((flat.size, model.n_modes))
    g[order] = model.gains(flat[order])[:, 0]
    return g.reshape(r0.size, wavelengths.size, model.n_modes)


def edge_errors(gains: xr.DataArray, variances: np.ndarray, band_sets: dict | None = None) -> xr.DataArray:
    """The band-edge rms of every band set, error kind and weighting (module docstring).

    Parameters
    ----------
    gains : xarray.DataArray, dims (r0, wavelength, mode)
        Optical gains at (at least) :func:`band_edge_wavelengths` [wavelength in m].
    variances : ndarray, shape (n_mode,)
        Turbulent variance of each mode (any units: only the relative weights enter).
    band_sets : dict, optional
        ``{name: {band: (min, centre, max) [m]}}`` for the bands :data:`BANDS`; default
        :data:`BAND_SETS`.

    Returns
    -------
    xarray.DataArray, dims (band_set, error_kind, weighting, band, r0, edge)
    """
    wl = gains["wavelength"].values
    g = gains.transpose("r0", "wavelength", "mode").values

    def at(w):
        i = int(np.argmin(np.abs(wl - w)))
        if abs(wl[i] - w) > 1e-12:
            raise ValueError(f"gains: no wavelength at {w * 1e9:.1f} nm")
        return g[:, i]

    sets = BAND_SETS if band_sets is None else band_sets
    weights = {"uniform": np.ones(g.shape[-1]), "variance": np.asarray(variances, float)}
    out = np.empty((len(sets), len(ERRORS), len(WEIGHTINGS), len(BANDS), g.shape[0], len(EDGES)))
    for s, bands in enumerate(sets.values()):
        for b, name in enumerate(BANDS):
            lo, c, hi = bands[name]
            gc = at(c)
            for e, w in enumerate((lo, hi)):
                diff = gc - at(w)  # (n_r0, n_mode)
                for k, d in enumerate((diff, diff / gc)):
                    for j, wk in enumerate(WEIGHTINGS):
                        wt = weights[wk]
                        out[s, k, j, b, :, e] = np.sqrt((wt * d**2).sum(-1) / wt.sum())
    return xr.DataArray(
        out, dims=("band_set", "error_kind", "weighting", "band", "r0", "edge"),
        coords={"band_set": list(sets), "error_kind": list(ERRORS), "weighting": list(WEIGHTINGS),
                "band": list(BANDS), "r0": ("r0", gains["r0"].values, {"units": "m"}), "edge": list(EDGES)},
        attrs={"long_name": "rms over modes of g(band centre) - g(band edge)", "units": "1"},
    )


def band_edge_task(cfg, params: dict) -> dict:
    """Sweep task: the band-edge tables of one sensor (``params["modulation"]``) and correction
    band (``params["correction"]``, default ``"modes"``).

    Returns ``band_edge_rms`` (:func:`edge_errors`) and ``optical_gain`` (r0, wavelength, mode)
    at :func:`band_edge_wavelengths`, so that other definitions can be derived from results.nc.
    """
    kind = params.get("modulation", "fixed_angle")
    correction = params.get("correction", "modes")
    if kind not in MODULATIONS:
        raise ValueError(f"task.modulation: must be one of {', '.join(MODULATIONS)} (got {kind!r})")
    if correction not in CORRECTIONS:
        raise ValueError(f"task.correction: must be one of {', '.join(CORRECTIONS)} (got {correction!r})")
    pupil = pupil_from_config(cfg.telescope)
    basis = kl_basis(DeformableMirror.from_config(cfg.dm, cfg.telescope, pupil), R0S[-1], cfg.atmosphere.L0, cfg.dm.n_modes)
    wl = band_edge_wavelengths()
    if kind == "fixed_angle":
        g = FittingErrorGains(cfg, wl, basis=basis, correction=correction).gains(list(R0S))
    else:
        g = per_wavelength_gains(cfg, wl, R0S, basis=basis, correction=correction, reference=get_band("Z").centre_m)
    gains = xr.DataArray(g, dims=("r0", "wavelength", "mode"),
                         coords={"r0": list(R0S), "wavelength": ("wavelength", wl, {"units": "m"}), "mode": np.arange(g.shape[-1])},
                         attrs={"long_name": "optical gain (fitting-error PSF, convolutional model)", "units": "1"})
    return {"band_edge_rms": edge_errors(gains, basis.variances), "optical_gain": gains}


# --------------------------------------------------------------------------- headline
def _key(r0: float, edge: str) -> str:
    return f"{r0 * 100:g}cm_{edge}"


def variant_table(results: xr.Dataset) -> dict[str, xr.DataArray]:
    """``{"modulation/correction/band_set/error/weighting": DataArray (band, r0, edge)}`` from a
    sweep's results.nc (dims ``task_modulation``, ``task_correction`` if swept, ``repeat``)."""
    rms = results["band_edge_rms"].isel(repeat=0) if "repeat" in results["band_edge_rms"].dims else results["band_edge_rms"]
    mods = [str(m) for m in results["task_modulation"].values] if "task_modulation" in rms.dims else ["fixed_angle"]
    cors = [str(c) for c in results["task_correction"].values] if "task_correction" in rms.dims else ["modes"]
    out = {}
    for m in mods:
        for c in cors:
            sel = {k: v for k, v in (("task_modulation", m), ("task_correction", c)) if k in rms.dims}
            r = rms.sel(sel)
            for s in r["band_set"].values:
                for e in r["error_kind"].values:
                    for w in r["weighting"].values:
                        out[f"{m}/{c}/{s}/{e}/{w}"] = r.sel(band_set=s, error_kind=e, weighting=w).transpose("band", "r0", "edge")
    return out


def _orderings(t: xr.DataArray) -> dict[str, bool]:
    v = t.sel(band=list(BANDS), r0=list(R0S), edge=list(EDGES)).values  # (band, r0, edge)
    return {
        "lower_edge_larger": bool(np.all(v[..., 0] > v[..., 1])),
        "r0_8cm_larger": bool(np.all(v[:, 0] > v[:, 1])),
        "z_to_h_decreasing": bool(np.all(np.diff(v, axis=0) < 0)),
    }


def analyse(results: xr.Dataset) -> dict:
    """Headline: per variant its 16 entries, their ratios to the paper, the largest
    ``|ln(ratio)|``, the lower/upper asymmetry per band and r0, and the paper's orderings
    (lower edge > upper edge, 8 cm > 16 cm, Z > Y > J > H); the variants sorted by
    ``max_abs_log_ratio``, the best one (``chosen``) and the paper's table."""
    variants: dict[str, dict[str, Any]] = {}
    for name, t in variant_table(results).items():
        entries, ratios, asym = {}, {}, {}
        for b in BANDS:
            entries[b] = {_key(r, e): float(t.sel(band=b, r0=r, edge=e)) for r in R0S for e in EDGES}
            ratios[b] = {k: v / PAPER[(b, r, e)] for (k, v), (r, e) in zip(entries[b].items(), [(r, e) for r in R0S for e in EDGES])}
            asym[b] = {f"{r * 100:g}cm": entries[b][_key(r, "min")] / entries[b][_key(r, "max")] for r in R0S}
        logs = np.log([v for b in BANDS for v in ratios[b].values()])
        a = [v for b in BANDS for v in asym[b].values()]
        variants[name] = {
            "entries": entries,
            "ratio_to_paper": ratios,
            "max_abs_log_ratio": float(np.abs(logs).max()),
            "ratio_min": float(np.exp(logs.min())),
            "ratio_max": float(np.exp(logs.max())),
            "geometric_mean_ratio": float(np.exp(logs.mean())),
            "asymmetry_min_over_max": asym,
            "asymmetry_range": [float(min(a)), float(max(a))],
            "orderings": _orderings(t),
        }
    order = sorted(variants, key=lambda k: variants[k]["max_abs_log_ratio"])
    pa = [PAPER[(b, r, "min")] / PAPER[(b, r, "max")] for b in BANDS for r in R0S]
    return {
        "chosen": order[0],
        "ranking": order,
        "variants": variants,
        "paper": {b: {_key(r, e): PAPER[(b, r, e)] for r in R0S for e in EDGES} for b in BANDS},
        "paper_asymmetry_range": [float(min(pa)), float(max(pa))],
        "n_modes": int(results.sizes.get("mode", 0)),
    }


def plot(results: xr.Dataset):
    """The paper's table as grouped bars: per band, r0 and edge, the paper's value and ours for
    the best variant, the filters' edges with absolute errors (both sensors) and the best of
    each sensor (log scale)."""
    import matplotlib.pyplot as plt

    h = analyse(results)
    table = variant_table(results)
    shown = [h["chosen"], "fixed_angle/modes/standard/absolute/uniform", "per_wavelength/modes/standard/absolute/uniform"]
    for kind in MODULATIONS:
        best = next((k for k in h["ranking"] if k.startswith(kind + "/")), None)
        if best:
            shown.append(best)
    shown = [k for i, k in enumerate(shown) if k in table and k not in shown[:i]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
    n = len(shown) + 1
    width = 0.8 / n
    for ax, r0 in zip(axes, R0S):
        x = np.arange(len(BANDS) * len(EDGES))
        labels = [f"{b}\n{'min' if e == 'min' else 'max'} λ" for b in BANDS for e in EDGES]
        ax.bar(x - 0.4 + width / 2, [PAPER[(b, r0, e)] for b in BANDS for e in EDGES], width, color="k", label="paper")
        for i, k in enumerate(shown, start=1):
            t = table[k]
            ax.bar(x - 0.4 + (i + 0.5) * width, [float(t.sel(band=b, r0=r0, edge=e)) for b in BANDS for e in EDGES], width,
                   label=f"{k} (max |ln ratio| {h['variants'][k]['max_abs_log_ratio']:.2f})")
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_yscale("log")
        ax.set_title(f"r0 = {r0 * 100:g} cm")
        ax.set_xlabel("colour band, edge")
    axes[0].set_ylabel("rms optical-gain error, centre vs edge")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.025 * (n + 1), 1, 1))
    return fig


# --------------------------------------------------------------------------- claim
@claim(
    "H13",
    studies=("og_band_edges",),
    paper=("Table tab:rms_og_colours: rms error between the optical gains at the central wavelength of each colour band "
           "and at its edges (Z, Y, J, H; r0 = 8 and 16 cm), 0.010-0.126, larger at the lower edge (2.3-2.7x), "
           "larger at 8 cm, decreasing from Z to H"),
    thresholds=("reproduced: the chosen (best) definition within 30% of every paper entry; partly: within 2x of every "
                "entry, or the paper's three orderings right (lower > upper edge, 8 > 16 cm, Z > Y > J > H); "
                "otherwise not reproduced"),
)
def judge_h13(headlines: dict[str, dict]) -> Verdict:
    """Verdict of H13 from the ``og_band_edges`` headline's chosen variant."""
    h = headlines["og_band_edges"]
    name = h["chosen"]
    v = h["variants"][name]
    lo, hi = v["ratio_min"], v["ratio_max"]
    order = v["orderings"]
    numbers = {"chosen": name, "ratio_min": lo, "ratio_max": hi, "max_abs_log_ratio": v["max_abs_log_ratio"],
               "asymmetry_min": v["asymmetry_range"][0], "asymmetry_max": v["asymmetry_range"][1],
               "paper_asymmetry_min": h["paper_asymmetry_range"][0], "paper_asymmetry_max": h["paper_asymmetry_range"][1]}
    notes = [f"{name}: each entry {lo:.2f}-{hi:.2f} x the paper's; lower/upper asymmetry "
             f"{v['asymmetry_range'][0]:.2f}-{v['asymmetry_range'][1]:.2f} (paper "
             f"{h['paper_asymmetry_range'][0]:.2f}-{h['paper_asymmetry_range'][1]:.2f})",
             "orderings: " + ", ".join(f"{k} {'yes' if ok else 'no'}" for k, ok in order.items())]
    if 0.7 <= lo and hi <= 1.3:
        return Verdict("reproduced", numbers, notes)
    if (0.5 <= lo and hi <= 2.0) or all(order.values()):
        return Verdict("partly", numbers, notes)
    return Verdict("not reproduced", numbers, notes)
