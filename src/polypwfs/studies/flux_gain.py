"""The paper's flux figure: photons per band per spectral type, the Z+Y+J+H gain (H1) and count rates (H2).

Sec. "Reference Design" (Fig. ``fig:Flux``): photons per 20 cm square subaperture incident on the
detector in Z, Y, J and H for an A0, G, K and M dwarf of V = 10 with a system throughput of 0.25;
"the total flux available for wavefront sensing increases by factors of 2.0 to 4.5, depending on
spectral type, by using all four wavebands instead of just H-band" (H1).

Sec. "Wavefront Sensor Band": "From Fig. Flux, assuming 4 pixels/subaperture and a system
throughput of 0.4, a 10th magnitude K or M star would provide 20k photons/pixel/s across the Z to
H-bands. A neutral density filter would be needed for stars brighter than ~12th magnitude; MEC
has a maximum count rate ... of 5k photons/pixel/s" (H2). The magnitude is taken in **V**: the
sentence is derived "from Fig. Flux", which is drawn for V = 10 (docs/photometry.md, "H2").

Per case (one spectral type, axis ``task.spectral_type``) :func:`flux_task` evaluates the
package's photometry (:mod:`polypwfs.spectral.photometry`: Vega zero points, Mamajek's dwarf
colours, the mean-preserving power-law spectrum):

    N_b = n_b W_b d^2 T                       photons s^-1 subaperture^-1 in band b   (QE = 1)
    G = (N_Z + N_Y + N_J + N_H) / N_H                                                  (H1)
    N_pix = sum_b N_b(T = 0.4) / n_pix,   m_ND = 10 + 2.5 log10(N_pix(10) / C)         (H2)

with d = 20 cm, n_pix = 4 and C = 5000 photons/pixel/s (MEC's cap, Walter et al. 2019; the
``mec`` detector preset). No closed loop, no calibration: each case takes milliseconds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

from ..spectral.photometry import (
    magnitude_at_count_rate,
    photons_per_pixel,
    photons_per_subaperture,
    spectral_types,
)
from ..wfs.mkid import DETECTOR_PRESETS
from .claims import Verdict, claim

__all__ = ["flux_task", "analyse", "plot", "judge_h1", "judge_h2", "WFS_BANDS", "FLUX_FIGURE", "COUNT_RATE"]

WFS_BANDS = ("Z", "Y", "J", "H")
"""The flux figure's bands (the paper's colour case 2)."""

FLUX_FIGURE: dict[str, Any] = {"magnitude": 10.0, "magnitude_band": "V", "subaperture_m": 0.20, "throughput": 0.25}
"""The flux figure's source and system (caption of Fig. ``fig:Flux``); QE = 1 ("incident on the detector")."""

COUNT_RATE = {"magnitude": 10.0, "magnitude_band": "V", "subaperture_m": 0.20, "throughput": 0.40,
              "pixels_per_subaperture": 4, "count_rate_cap": DETECTOR_PRESETS["mec"].max_count_rate}
"""Sec. "Wavefront Sensor Band": 4 pixels per subaperture, throughput 0.4, the 10th magnitude
in V (module docstring), MEC's cap of 5000 photons/pixel/s (Walter et al. 2019)."""

MAGNITUDE_BANDS = ("V", "R", "I", "J", "H")
"""Bands in which the "10th magnitude" of H2 is tried (V: the decision, module docstring; the others
show what the sentence would mean in them) for the per-pixel rate and the ND threshold m_ND."""

MEC_QE = DETECTOR_PRESETS["mec"].quantum_efficiency
"""MEC's quantum efficiency (the paper's detector table, 0.3): the detected-count variant of m_ND."""


def flux_task(cfg, params: dict) -> dict:
    """Photons per band and count rates for one dwarf type (``params["spectral_type"]``).

    ``cfg`` (the spec's base configuration) is not used: the flux figure fixes its own source and
    system (:data:`FLUX_FIGURE`, :data:`COUNT_RATE`).

    Returns
    -------
    dict
        ``photons_per_subaperture_per_s`` (band,) for the flux figure [photons s^-1 subaperture^-1];
        ``flux_gain_zyjh_over_h`` (G, H1); ``photons_per_pixel_per_s`` (magnitude_band,): Z..H summed
        for a star of 10th magnitude in that band, T = 0.4, 4 pixels [photons s^-1 pixel^-1];
        ``nd_magnitude`` (magnitude_band,) the magnitude at which that rate reaches the 5000
        photons/pixel/s cap [mag]; ``nd_magnitude_mec_qe`` the same in V for detected counts with
        MEC's QE of 0.3.
    """
    unknown = sorted(set(params) - {"spectral_type"})
    if unknown:
        raise ValueError(f"task.{unknown[0]}: unknown parameter of flux_gain (allowed: task.spectral_type)")
    if "spectral_type" not in params:
        raise ValueError("task.spectral_type: required (a dwarf type, e.g. G2V)")
    sp = params["spectral_type"]
    f = FLUX_FIGURE
    per_sub = photons_per_subaperture(sp, f["magnitude"], f["magnitude_band"], WFS_BANDS,
                                      subaperture_m=f["subaperture_m"], throughput=f["throughput"])
    c = COUNT_RATE
    geometry = {"subaperture_m": c["subaperture_m"], "pixels_per_subaperture": c["pixels_per_subaperture"],
                "throughput": c["throughput"]}
    per_pixel = [photons_per_pixel(sp, c["magnitude"], b, WFS_BANDS, **geometry).sum() for b in MAGNITUDE_BANDS]
    nd = [magnitude_at_count_rate(c["count_rate_cap"], sp, b, WFS_BANDS, **geometry) for b in MAGNITUDE_BANDS]
    by_band = {"magnitude_band": list(MAGNITUDE_BANDS)}
    nd_qe = magnitude_at_count_rate(c["count_rate_cap"], sp, "V", WFS_BANDS, quantum_efficiency=MEC_QE, **geometry)
    return {
        "photons_per_subaperture_per_s": xr.DataArray(per_sub, dims=["band"], coords={"band": list(WFS_BANDS)},
                                                      attrs={"units": "photons/s/subaperture"}),
        "flux_gain_zyjh_over_h": float(per_sub.sum() / per_sub[WFS_BANDS.index("H")]),
        "photons_per_pixel_per_s": xr.DataArray(np.array(per_pixel), dims=["magnitude_band"], coords=by_band,
                                                attrs={"units": "photons/s/pixel"}),
        "nd_magnitude": xr.DataArray(np.array(nd), dims=["magnitude_band"], coords=by_band, attrs={"units": "mag"}),
        "nd_magnitude_mec_qe": float(nd_qe),
    }


def _types(results: xr.Dataset) -> list[str]:
    """The swept types, ordered hot to cool (the colour table's order)."""
    order = {t: i for i, t in enumerate(spectral_types())}
    return sorted((str(t) for t in results["task_spectral_type"].values), key=lambda t: order.get(t, len(order)))


def analyse(results: xr.Dataset) -> dict:
    """The headline: per type the gain G, the per-pixel rate at V = 10, the ND magnitude; and the inputs.

    Types are listed hot to cool; every quantity is a mapping type -> number (``..._by_band``: band
    of the "10th magnitude" -> type -> number).
    """
    r = results.sel(repeat=0)
    types = _types(results)

    def per_type(name: str, **sel) -> dict[str, float]:
        return {t: float(r[name].sel(task_spectral_type=t, **sel)) for t in types}

    gain = per_type("flux_gain_zyjh_over_h")
    band = COUNT_RATE["magnitude_band"]
    return {
        "spectral_types": types,
        "flux_gain_zyjh_over_h": gain,
        "flux_gain_min": min(gain.values()),
        "flux_gain_max": max(gain.values()),
        "photons_per_subaperture_per_s": {
            t: {b: float(r["photons_per_subaperture_per_s"].sel(task_spectral_type=t, band=b)) for b in WFS_BANDS}
            for t in types
        },
        "photons_per_pixel_per_s_at_10mag": per_type("photons_per_pixel_per_s", magnitude_band=band),
        "nd_magnitude_V": per_type("nd_magnitude", magnitude_band=band),
        "photons_per_pixel_per_s_at_10mag_by_band": {
            str(b): per_type("photons_per_pixel_per_s", magnitude_band=b) for b in r["magnitude_band"].values},
        "nd_magnitude_by_band": {str(b): per_type("nd_magnitude", magnitude_band=b) for b in r["magnitude_band"].values},
        "nd_magnitude_V_mec_qe": per_type("nd_magnitude_mec_qe"),
        "magnitude_band": COUNT_RATE["magnitude_band"],
        "count_rate_cap_photons_per_pixel_per_s": COUNT_RATE["count_rate_cap"],
        "flux_figure": dict(FLUX_FIGURE),
        "count_rate_setup": {k: v for k, v in COUNT_RATE.items() if k != "count_rate_cap"},
    }


def plot(results: xr.Dataset):
    """The paper's flux figure (photons/subaperture/ms per band and type) and the Z+Y+J+H / H gain."""
    import matplotlib.pyplot as plt

    r = results.sel(repeat=0)
    types = _types(results)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.6, 1]})
    x = np.arange(len(types))
    width = 0.8 / len(WFS_BANDS)
    for i, band in enumerate(WFS_BANDS):
        per_ms = [float(r["photons_per_subaperture_per_s"].sel(task_spectral_type=t, band=band)) * 1e-3 for t in types]
        ax.bar(x + (i - 1.5) * width, per_ms, width, label=band)
    ax.set_xticks(x, types)
    ax.set_yscale("log")
    f = FLUX_FIGURE
    ax.set(xlabel="spectral type", ylabel="flux [photons / subaperture / ms]",
           title=f"V = {f['magnitude']:g}, {f['subaperture_m'] * 100:g} cm subapertures, throughput {f['throughput']:g}")
    ax.legend(title="band")
    gain = [float(r["flux_gain_zyjh_over_h"].sel(task_spectral_type=t)) for t in types]
    ax2.plot(x, gain, "ko-", label="this package")
    ax2.axhspan(2.0, 4.5, color="C1", alpha=0.2, label="paper: 2.0 to 4.5")
    ax2.set_xticks(x, types)
    ax2.set(xlabel="spectral type", ylabel="(Z+Y+J+H) / H photons", title="flux gain over H alone", ylim=(0, 5.5))
    ax2.legend()
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- claims
PAPER_GAIN_RANGE = (2.0, 4.5)
"""H1: "factors of 2.0 to 4.5, depending on spectral type"."""

GAIN_TOLERANCE = 0.20
"""Each end of our gain range must lie within 20% of the paper's end."""

INDEPENDENT_GAINS = {"A0V": 4.54, "G2V": 3.19, "K0V": 2.91, "K5V": 2.46, "M0V": 2.31, "M5V": 2.12}
"""(Z+Y+J+H)/H at fixed V computed independently (Tokunaga & Vacca 2005 zero points, Mamajek
dwarf colours; the project's reference ``physics_checks.md``): quoted in the verdict's notes."""


@claim("H1", studies=("flux_gain",),
       paper="Using Z+Y+J+H instead of H alone multiplies the wavefront-sensing flux by 2.0 to 4.5, depending "
             "on spectral type (A0, G, K, M), V = 10, 20 cm square subapertures, throughput 0.25 (flux figure)",
       thresholds="reproduced: the gain falls monotonically from the hottest type to the coolest (A0 -> M: blue "
                  "stars gain most) and each end of its range is within 20% of the paper's (min in [1.6, 2.4], "
                  "max in [3.6, 5.4]); partly: one of the two holds; otherwise not reproduced")
def judge_h1(headlines: dict[str, dict]) -> Verdict:
    h = headlines["flux_gain"]
    types = list(h["spectral_types"])
    gains = [float(h["flux_gain_zyjh_over_h"][t]) for t in types]
    ordered = len(gains) >= 2 and all(a > b for a, b in zip(gains, gains[1:]))
    lo, hi = min(gains), max(gains)
    range_ok = (abs(lo / PAPER_GAIN_RANGE[0] - 1) <= GAIN_TOLERANCE and abs(hi / PAPER_GAIN_RANGE[1] - 1) <= GAIN_TOLERANCE)
    status = "reproduced" if ordered and range_ok else "partly" if ordered or range_ok else "not reproduced"
    numbers = {f"gain_{t}": g for t, g in zip(types, gains)}
    numbers.update(gain_min=lo, gain_max=hi, paper_min=PAPER_GAIN_RANGE[0], paper_max=PAPER_GAIN_RANGE[1])
    notes = [f"gain {hi:.2f} ({types[int(np.argmax(gains))]}) to {lo:.2f} ({types[int(np.argmin(gains))]}); paper 2.0 to 4.5"]
    notes.append("falls monotonically from hot to cool types" if ordered else "not monotonic from hot to cool types")
    checked = [t for t in types if t in INDEPENDENT_GAINS]
    if checked:
        dev = max(abs(h["flux_gain_zyjh_over_h"][t] / INDEPENDENT_GAINS[t] - 1) for t in checked)
        numbers["max_deviation_from_independent_check_percent"] = 100 * dev
        notes.append(f"within {100 * dev:.2f}% of the independent computation ({', '.join(checked)})")
    return Verdict(status, numbers, notes)


PAPER_RATE = 20e3
PAPER_RATE_INTERVAL = (15e3, 25e3)
"""H2's "20k photons/pixel/s" as printed to one significant figure: [15k, 25k)."""

PAPER_ND_MAGNITUDE = 12.0
PAPER_ND_INTERVAL = (11.5, 12.5)
"""H2's "~12th magnitude", a whole magnitude: [11.5, 12.5)."""


def _class_matches(values: dict[str, float], cls: str, interval: tuple[float, float]) -> tuple[bool, list[str]]:
    """Whether a subtype of class ``cls`` (K, M) falls in ``interval``; the class's subtypes."""
    members = [t for t in values if t.upper().startswith(cls)]
    return any(interval[0] <= values[t] < interval[1] for t in members), members


@claim("H2", studies=("flux_gain",),
       paper="A 10th-magnitude K or M star, 4 pixels per subaperture, throughput 0.4: about 20k photons/pixel/s "
             "over Z..H; MEC saturates at 5k photons/pixel/s, so a neutral density filter is needed brighter "
             "than about 12th magnitude (Sec. 'Wavefront Sensor Band'; magnitude read as V, from the flux figure)",
       thresholds="a spectral class (K, M) matches when one of its subtypes gives 15k-25k photons/pixel/s at "
                  "V = 10 (20k to one significant figure) and one gives the 5k cap at V in [11.5, 12.5) "
                  "(~12th magnitude); reproduced: both K and M match; partly: one class matches; otherwise "
                  "not reproduced")
def judge_h2(headlines: dict[str, dict]) -> Verdict:
    h = headlines["flux_gain"]
    rate, nd = h["photons_per_pixel_per_s_at_10mag"], h["nd_magnitude_V"]
    numbers: dict[str, float | str] = {"magnitude_band": h.get("magnitude_band", "V")}
    matched, notes = [], []
    for cls in ("K", "M"):
        rate_ok, members = _class_matches(rate, cls, PAPER_RATE_INTERVAL)
        nd_ok, _ = _class_matches(nd, cls, PAPER_ND_INTERVAL)
        for t in members:
            numbers[f"photons_per_pixel_per_s_{t}"] = float(rate[t])
            numbers[f"nd_magnitude_V_{t}"] = float(nd[t])
        if not members:
            notes.append(f"no {cls} dwarf in the headline")
            continue
        if rate_ok and nd_ok:
            matched.append(cls)
        span = ", ".join(f"{t} {rate[t] / 1e3:.1f}k (ND below V = {nd[t]:.2f})" for t in members)
        notes.append(f"{cls}: {span} -> {'matches' if rate_ok and nd_ok else 'does not match'} 20k / ~12th mag")
    status = "reproduced" if matched == ["K", "M"] else "partly" if matched else "not reproduced"
    if status == "partly":
        notes.append(f"the paper's 'K or M' holds for {' and '.join(matched)} dwarfs only at the same V")
    return Verdict(status, numbers, notes)
