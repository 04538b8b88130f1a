"""Closed-loop optical-gain tracking: r0 recovered, and K-band Strehl with/without compensation.

Paper Figs. "r0 vs cases", "Strehl vs cases" and "SR vs frame rate" for colour cases 2 (Z, Y,
J, H) and 4 (Z, Y): noise-free loops on the paper's system with the tracker on; each case is
run with compensation off and on, on identical turbulence (:meth:`AOSystem.reset`). r0 is the
mean ± standard deviation of the tracker's fits over the run after the first window.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import load_preset
from ..optical_gain.compensation import OpticalGainCompensator
from ..optical_gain.lut import load_or_build_lut
from ..simulation.loop import build, run
from . import register
from .runner import run_cases

__all__ = ["og_tracking"]


def _r0_grid(cfg) -> np.ndarray:
    og = cfg.optical_gain
    return np.geomspace(og.r0_min, og.r0_max, og.r0_points)


@register("og_tracking")
def og_tracking(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """r0 tracking and Strehl for cases 2 and 4 (one JSON per case in ``out/cases``)."""
    out = Path(out)
    base = load_preset("keck2-paper" if size == "full" else "demo").updated(
        **{
            "optical_gain.tracking": True,
            "optical_gain.method": "lsq",
            "optical_gain.window": "0.5 s" if size == "full" else "0.2 s",
            "optical_gain.update_period": "0.1 s",
        }
    )
    if size != "full":  # the demo system, noise-free as the paper's simulations
        base = base.updated(**{"source.magnitude": None, "detector.kind": "ideal", "run.duration": "0.6 s", "run.settle_time": "0.1 s"})
    cache = out / "lut-cache"
    state: dict[str, object] = {}

    def compute(key: str) -> dict:
        case, rate, r0_cm, comp = key.split("_")
        case_n, rate_hz, r0 = int(case[4:]), float(rate[:-2]), float(r0_cm[2:]) / 100
        tag = f"{case}_{rate}"
        if state.get("tag") != tag:
            cfg = base.updated(**{"pyramid.colour_case": case_n, "control.frame_rate": rate_hz})
            system = build(cfg)
            state.update(tag=tag, system=system, lut=load_or_build_lut(cfg, _r0_grid(cfg), cache, basis=system.basis))
        system, lut = state["system"], state["lut"]
        system.reset(**{"atmosphere.r0": r0, "optical_gain.compensation": comp == "comp"})
        tracker = OpticalGainCompensator(system, lut)
        result = run(system, step_hook=tracker)
        rec = tracker.record
        t = np.array(rec.time)
        r0_fit = np.array(rec.r0)
        keep = t > base.optical_gain.window  # the first window is still filling
        return {
            "case": case_n,
            "bands": list(system.band_names),
            "frame_rate_hz": rate_hz,
            "r0_true_m": r0,
            "compensation": comp == "comp",
            "r0_mean_m": float(np.mean(r0_fit[keep])) if keep.any() else float("nan"),
            "r0_std_m": float(np.std(r0_fit[keep])) if keep.any() else float("nan"),
            "r0_fits": int(keep.sum()),
            "strehl_k": result.summary["strehl_k"],
            "residual_rms_nm": result.summary["residual_rms_nm"],
            "frames": result.summary["frames"],
            "preset": base.name,
        }

    keys = []
    for case in (2, 4):
        for r0 in (8, 16):
            keys += [f"case{case}_500Hz_r0{r0}_{c}" for c in ("nocomp", "comp")]
        keys += [f"case{case}_250Hz_r08_{c}" for c in ("nocomp", "comp")]
    return run_cases(out, keys, compute, progress=progress)
