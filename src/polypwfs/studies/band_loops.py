"""Single-band Z, single-band H and polychromatic Z+Y+J+H loops at r0 = 8 and 16 cm.

The paper's system (``keck2-paper``), noise-free, no optical-gain compensation: the same
configuration with only ``pyramid.bands`` changed (issue #2 closing figures). One calibrated
system per band set; r0 changes by :meth:`AOSystem.reset` (calibration does not depend on r0).
"""

from __future__ import annotations

from pathlib import Path

from ..config import load_preset
from ..simulation.loop import build, run
from . import register
from .runner import run_cases

__all__ = ["band_loops"]

BAND_SETS = {"Z": ["Z"], "H": ["H"], "ZYJH": ["Z", "Y", "J", "H"]}
R0S = (0.08, 0.16)


@register("band_loops")
def band_loops(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """K-band Strehl of the three loops at two r0 (one JSON per case in ``out/cases``)."""
    out = Path(out)
    base = load_preset("keck2-paper" if size == "full" else "demo").updated(
        **{"optical_gain.tracking": False, "optical_gain.compensation": False}
    )
    if size != "full":  # the demo system, noise-free as the paper's simulations
        base = base.updated(**{"source.magnitude": None, "detector.kind": "ideal", "run.duration": "0.3 s", "run.settle_time": "0.1 s"})
    systems: dict[str, object] = {}

    def compute(key: str) -> dict:
        name, r0_cm = key.split("_r0_")
        if name not in systems:
            systems.clear()  # one calibrated system in memory at a time
            systems[name] = build(base.updated(**{"pyramid.bands": BAND_SETS[name]}))
        system = systems[name]
        system.reset(**{"atmosphere.r0": float(r0_cm) / 100})
        result = run(system)
        s = result.summary
        return {
            "bands": name,
            "r0_m": float(r0_cm) / 100,
            "strehl_k": s["strehl_k"],
            "strehl_k_marechal": s["strehl_k_marechal"],
            "residual_rms_nm": s["residual_rms_nm"],
            "frames": s["frames"],
            "frame_rate_hz": s["frame_rate_hz"],
            "preset": base.name,
            "seed": s["seed"],
        }

    keys = [f"{name}_r0_{r0 * 100:g}" for name in BAND_SETS for r0 in R0S]
    return run_cases(out, keys, compute, progress=progress)
