"""Closed-loop optical-gain tracking: r0 recovered, and K-band Strehl with/without compensation.

Paper Figs. "r0 vs cases", "Strehl vs cases" and "SR vs frame rate" for colour cases 2 (Z, Y,
J, H) and 4 (Z, Y): noise-free loops on the paper's system with the tracker on
(``hooks: {og_tracking: true}``); each case is run with compensation off and on, on identical
turbulence (``same_turbulence``). r0 is the mean ± standard deviation of the tracker's fits
over the run after the first window (variables ``r0_mean_m``, ``r0_std_m``, ``r0_fits``).
"""

from __future__ import annotations

import xarray as xr

from ..spectral.cases import colour_case

__all__ = ["analyse"]


def analyse(results: xr.Dataset) -> dict:
    """The table ``{"case2_500Hz_r08_comp": {...}, ...}``."""
    table = {}
    for case in results["pyramid_colour_case"].values:
        for comp in results["optical_gain_compensation"].values:
            for z in range(results.sizes["zip"]):
                c = results.sel(pyramid_colour_case=case, optical_gain_compensation=comp, repeat=0).isel(zip=z)
                rate, r0 = float(c["control_frame_rate"]), float(c["atmosphere_r0"])
                key = f"case{int(case)}_{rate:g}Hz_r0{r0 * 100:g}_{'comp' if comp else 'nocomp'}"
                table[key] = {
                    "case": int(case),
                    "bands": [b.name for b in colour_case(int(case))],
                    "frame_rate_hz": rate,
                    "r0_true_m": r0,
                    "compensation": bool(comp),
                    "r0_mean_m": float(c["r0_mean_m"]),
                    "r0_std_m": float(c["r0_std_m"]),
                    "r0_fits": int(c["r0_fits"]) if c["status"] == 0 else 0,
                    "strehl_k": float(c["strehl_k"]),
                    "residual_rms_nm": float(c["residual_rms_nm"]),
                    "frames": int(c["frames"]) if c["status"] == 0 else 0,
                    "status": int(c["status"]),
                }
    return table
