"""Closed-loop optical-gain tracking: r0 recovered, and K-band Strehl with/without compensation.

Paper Figs. "r0 vs cases", "Strehl vs cases" and "SR vs frame rate" (Sec. 5.4, claims H7, H8,
H9): noise-free loops on the paper's system with the tracker on (``hooks: {og_tracking: true}``,
LSQ ratios over a 0.5 s sliding window, r0 fitted on the OG look-up table every 0.1 s); every
(colour case, frame rate) is run at r0 = 8 and 16 cm, with compensation off and on, on identical
turbulence (``same_turbulence``).

Per case the headline gives

- ``r0_mean_m``, ``r0_std_m``: mean and standard deviation of the tracker's r0 fits after the
  first window (the paper's error bars: "standard deviation of the measurements at 500 Hz over
  4 seconds of data");
- ``strehl_k``: long-exposure K-band (2.2 um) Strehl after the settling time;
- ``ratio_rms_error``: rms over the non-reference bands and the modes of (tracked ratio, averaged
  over the updates after the first window) - (true ratio from the closed-loop PSF of the last
  ``optical_gain.truth_frames`` frames, convolutional model);
- ``r0_error``: ``sqrt(bias^2 + std^2) / r0_true``, the tracking error H7 ranks the cases by;

and ``strehl_gain`` the Strehl with compensation minus without, per (case, rate, r0).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from ..spectral.cases import colour_case
from .claims import Verdict, claim

__all__ = ["analyse", "plot", "case_key", "judge_h7", "judge_h8", "judge_h9"]

R0_STABLE_BIAS = 0.15
"""H7: largest |mean - true| / true at r0 = 8 cm for a track to count as "stable"."""
R0_STABLE_SCATTER = 0.05
"""H7: largest std / true at r0 = 8 cm for a track to count as "stable" (paper's error bars are
a few per cent at 8 cm)."""
GAIN_8CM_MIN = 0.05
"""H8: smallest mean Strehl gain at 8 cm, 500 Hz (paper: about +0.1) for "markedly"."""
GAIN_16CM_MAX = 0.03
"""H8: largest |Strehl gain| at 16 cm, 500 Hz, for "not significantly"."""


def case_key(case: int, rate_hz: float, r0_m: float) -> str:
    """``case2_500Hz_r0_8cm``: the key of one (colour case, frame rate, r0)."""
    return f"case{int(case)}_{rate_hz:g}Hz_r0_{r0_m * 100:g}cm"


def _cases(results: xr.Dataset):
    """Yield ``(coords, case_dataset)`` for every case of the sweep: ``coords`` maps the spec's
    axes (``pyramid_colour_case``, ``control_frame_rate``, ``atmosphere_r0``,
    ``optical_gain_compensation``) to their values, whether they are grid or zip axes."""
    dims = list(results["status"].dims)
    zip_names = [n for n, c in results.coords.items() if c.dims == ("zip",)]
    for idx in np.ndindex(*results["status"].shape):
        sel = dict(zip(dims, idx))
        c = results.isel(sel)
        coords = {d: c[d].item() for d in dims if d not in ("zip", "repeat") and d in c.coords}
        coords.update({n: c[n].item() for n in zip_names})
        if sel.get("repeat", 0) == 0:
            yield coords, c


def _num(c: xr.Dataset, name: str) -> float | None:
    """A finite float of the case, or None (JSON null) when missing or NaN."""
    if name not in c:
        return None
    v = float(c[name])
    return v if math.isfinite(v) else None


def analyse(results: xr.Dataset) -> dict:
    """The headline ``{"cases": {KEY_comp|KEY_nocomp: {...}}, "strehl_gain": {KEY: dSR}}``.

    ``KEY`` is :func:`case_key`; every number is SI or dimensionless (Strehl, ratios).
    """
    cases: dict[str, dict] = {}
    for coords, c in _cases(results):
        case, rate = int(coords["pyramid_colour_case"]), float(coords["control_frame_rate"])
        r0, comp = float(coords["atmosphere_r0"]), bool(coords["optical_gain_compensation"])
        ok = int(c["status"]) == 0
        r0_mean, r0_std = _num(c, "r0_mean_m"), _num(c, "r0_std_m")
        err = math.hypot(r0_mean - r0, r0_std) / r0 if ok and r0_mean is not None and r0_std is not None else None
        cases[f"{case_key(case, rate, r0)}_{'comp' if comp else 'nocomp'}"] = {
            "case": case,
            "bands": [b.name for b in colour_case(case)],
            "frame_rate_hz": rate,
            "r0_true_m": r0,
            "compensation": comp,
            "r0_mean_m": r0_mean if ok else None,
            "r0_std_m": r0_std if ok else None,
            "r0_error": err,
            "r0_fits": int(c["r0_fits"]) if ok and _num(c, "r0_fits") is not None else 0,
            "strehl_k": _num(c, "strehl_k") if ok else None,
            "residual_rms_nm": _num(c, "residual_rms_nm") if ok else None,
            "ratio_rms_error": _num(c, "ratio_rms_error") if ok else None,
            "frames": int(c["frames"]) if ok else 0,
            "status": int(c["status"]),
        }
    gain = {}
    for key, row in cases.items():
        if key.endswith("_comp"):
            base = key.removesuffix("_comp")
            off = cases.get(f"{base}_nocomp")
            if off is not None and row["strehl_k"] is not None and off["strehl_k"] is not None:
                gain[base] = row["strehl_k"] - off["strehl_k"]
    return {"cases": cases, "strehl_gain": gain}


# --------------------------------------------------------------------------- figure
def _axes(ax, ylabel: str, title: str, cases: list[int]) -> None:
    ax.set_xlabel("colour case")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.set_xticks(cases)
    ax.legend(fontsize=7)


def plot(results: xr.Dataset):
    """Three panels like the paper's figures: tracked r0 vs colour case (500 Hz, compensation on,
    error bars = std of the fits), K-band Strehl vs case with/without compensation (500 Hz), and
    K-band Strehl vs frame rate for cases 2 and 4; r0 = 8 cm (blue) and 16 cm (orange)."""
    import matplotlib.pyplot as plt

    h = analyse(results)["cases"]
    rows = list(h.values())
    r0s = sorted({r["r0_true_m"] for r in rows})
    colours = {r0: f"C{i}" for i, r0 in enumerate(r0s)}
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))

    def pick(**kw):
        return sorted((r for r in rows if all(r[k] == v for k, v in kw.items())), key=lambda r: (r["case"], r["frame_rate_hz"]))

    ax = axes[0]
    for i, r0 in enumerate(r0s):
        sel = [r for r in pick(r0_true_m=r0, compensation=True, frame_rate_hz=500.0) if r["r0_mean_m"] is not None]
        x = np.array([r["case"] for r in sel]) + (i - 0.5) * 0.12
        ax.errorbar(x, [r["r0_mean_m"] * 100 for r in sel], yerr=[r["r0_std_m"] * 100 for r in sel], fmt="o", capsize=3,
                    color=colours[r0], label=f"tracked, r0 = {r0 * 100:g} cm")
        ax.axhline(r0 * 100, color=colours[r0], ls=":", lw=1)
    _axes(ax, "tracked r0 at 500 nm [cm]", "r0 tracking, 500 Hz", sorted({r["case"] for r in rows}))

    ax = axes[1]
    for r0 in r0s:
        for comp, marker, ls in ((False, "s", "--"), (True, "o", "-")):
            sel = [r for r in pick(r0_true_m=r0, compensation=comp, frame_rate_hz=500.0) if r["strehl_k"] is not None]
            ax.plot([r["case"] for r in sel], [r["strehl_k"] for r in sel], marker=marker, ls=ls, color=colours[r0],
                    label=f"r0 = {r0 * 100:g} cm, {'with' if comp else 'without'} OG compensation")
    _axes(ax, "K-band Strehl ratio", "Strehl vs colour case, 500 Hz", sorted({r["case"] for r in rows}))

    ax = axes[2]
    for r0 in r0s:
        for case, marker in ((2, "o"), (4, "^")):
            for comp, ls in ((False, "--"), (True, "-")):
                sel = [r for r in pick(r0_true_m=r0, compensation=comp, case=case) if r["strehl_k"] is not None]
                if len(sel) < 2:
                    continue
                ax.plot([r["frame_rate_hz"] for r in sel], [r["strehl_k"] for r in sel], marker=marker, ls=ls,
                        color=colours[r0], label=f"case {case}, r0 = {r0 * 100:g} cm, {'comp.' if comp else 'no comp.'}")
    ax.set_xscale("log")
    rates = sorted({r["frame_rate_hz"] for r in rows})
    ax.set_xticks(rates, [f"{r:g}" for r in rates])
    ax.minorticks_off()
    ax.set_xlabel("frame rate [Hz]")
    ax.set_ylabel("K-band Strehl ratio")
    ax.set_title("Strehl vs frame rate, cases 2 and 4")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- claims
def _rows(headlines: dict, **kw) -> list[dict]:
    rows = headlines["og_tracking"]["cases"].values()
    return [r for r in rows if all(r[k] == v for k, v in kw.items()) and r["status"] == 0]


@claim(
    "H7", studies=("og_tracking",),
    paper="r0 tracked from the OG ratios over 4 s at 500 Hz is stable at r0 = 8 cm for all colour cases; at 16 cm "
          "cases 1 and 2 (6 and 4 bands) track better than the two-band cases 3-5 (Fig. r0_vs_cases)",
    thresholds=f"stable at 8 cm: every case at 500 Hz with compensation has |mean - r0| / r0 <= {R0_STABLE_BIAS} and "
               f"std / r0 <= {R0_STABLE_SCATTER}; tracking error e = sqrt(bias^2 + std^2) / r0 at 16 cm. "
               "reproduced: stable at 8 cm and the largest e of cases 1, 2 below the smallest e of cases 3-5; "
               "partly: stable at 8 cm and the mean e of cases 1, 2 below the mean e of cases 3-5, or the 16 cm "
               "ranking holds but 8 cm is not stable; otherwise not reproduced",
)
def judge_h7(headlines: dict) -> Verdict:
    rows8 = _rows(headlines, r0_true_m=0.08, frame_rate_hz=500.0, compensation=True)
    rows16 = _rows(headlines, r0_true_m=0.16, frame_rate_hz=500.0, compensation=True)
    if not rows8 or not rows16:
        return Verdict("not reproduced", notes=["no 500 Hz compensated runs at both r0"])
    bias8 = max(abs(r["r0_mean_m"] - 0.08) / 0.08 for r in rows8)
    std8 = max(r["r0_std_m"] / 0.08 for r in rows8)
    stable = bias8 <= R0_STABLE_BIAS and std8 <= R0_STABLE_SCATTER
    multi = [r["r0_error"] for r in rows16 if r["case"] in (1, 2)]
    two = [r["r0_error"] for r in rows16 if r["case"] in (3, 4, 5)]
    numbers = {"r0_bias_8cm_max": bias8, "r0_scatter_8cm_max": std8,
               "r0_error_16cm_multiband_max": max(multi) if multi else None,
               "r0_error_16cm_twoband_min": min(two) if two else None}
    notes = [f"cases at 8 cm: {sorted(r['case'] for r in rows8)}; at 16 cm: {sorted(r['case'] for r in rows16)}"]
    if not multi or not two:
        notes.append("the 16 cm ranking needs a case 1 or 2 and a case 3, 4 or 5")
        return Verdict("partly" if stable else "not reproduced", numbers, notes)
    strict = max(multi) < min(two)
    loose = np.mean(multi) < np.mean(two)
    if stable and strict:
        status = "reproduced"
    elif (stable and loose) or strict:
        status = "partly"
    else:
        status = "not reproduced"
    return Verdict(status, numbers, notes)


@claim(
    "H8", studies=("og_tracking",),
    paper="OG tracking raises the K-band Strehl markedly at r0 = 8 cm (about +0.1 at 500 Hz, bright star), not "
          "significantly at 16 cm (noise-free; Fig. strehl_vs_cases)",
    thresholds=f"gain = SR(comp) - SR(no comp) per colour case at 500 Hz. reproduced: every gain at 8 cm > 0, their "
               f"mean >= {GAIN_8CM_MIN}, and every |gain| at 16 cm <= {GAIN_16CM_MAX}; partly: the mean gain at 8 cm is "
               "positive and larger than the mean gain at 16 cm; otherwise not reproduced",
)
def judge_h8(headlines: dict) -> Verdict:
    gains = headlines["og_tracking"]["strehl_gain"]
    g8 = {k: v for k, v in gains.items() if k.endswith("_500Hz_r0_8cm")}
    g16 = {k: v for k, v in gains.items() if k.endswith("_500Hz_r0_16cm")}
    if not g8 or not g16:
        return Verdict("not reproduced", notes=["no 500 Hz gains at both r0"])
    m8, m16 = float(np.mean(list(g8.values()))), float(np.mean(list(g16.values())))
    numbers = {"strehl_gain_8cm_mean": m8, "strehl_gain_8cm_min": min(g8.values()), "strehl_gain_16cm_mean": m16,
               "strehl_gain_16cm_max_abs": max(abs(v) for v in g16.values()), "paper_strehl_gain_8cm": 0.1}
    if min(g8.values()) > 0 and m8 >= GAIN_8CM_MIN and numbers["strehl_gain_16cm_max_abs"] <= GAIN_16CM_MAX:
        status = "reproduced"
    elif m8 > 0 and m8 > m16:
        status = "partly"
    else:
        status = "not reproduced"
    return Verdict(status, numbers, [f"{len(g8)} colour cases at 8 cm, {len(g16)} at 16 cm"])


@claim(
    "H9", studies=("og_tracking",),
    paper="At 250 Hz, without OG compensation SR < 0.2 (cases 2 and 4, r0 = 8 cm); with compensation SR > 0.5 "
          "(Fig. sr_vs_freq)",
    thresholds="reproduced: cases 2 and 4 at 250 Hz, 8 cm, both have SR(no comp) < 0.2 and SR(comp) > 0.5; partly: "
               "both have SR(comp) - SR(no comp) >= 0.2 (the compensation rescues the slow loop) but a bound of the "
               "paper is missed; otherwise not reproduced",
)
def judge_h9(headlines: dict) -> Verdict:
    numbers: dict[str, float] = {}
    met: list[bool] = []
    rescued: list[bool] = []
    for case in (2, 4):
        on = _rows(headlines, case=case, frame_rate_hz=250.0, r0_true_m=0.08, compensation=True)
        off = _rows(headlines, case=case, frame_rate_hz=250.0, r0_true_m=0.08, compensation=False)
        if not on or not off:
            return Verdict("not reproduced", numbers, [f"case {case}: no 250 Hz, 8 cm runs with and without compensation"])
        s_on, s_off = on[0]["strehl_k"], off[0]["strehl_k"]
        numbers[f"case{case}_250Hz_8cm_strehl_nocomp"] = s_off
        numbers[f"case{case}_250Hz_8cm_strehl_comp"] = s_on
        met.append(s_off < 0.2 and s_on > 0.5)
        rescued.append(s_on - s_off >= 0.2)
    status = "reproduced" if all(met) else "partly" if all(rescued) else "not reproduced"
    return Verdict(status, numbers, ["paper: SR < 0.2 without, > 0.5 with compensation"])
