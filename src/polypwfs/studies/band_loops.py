"""Single-band Z, single-band H and polychromatic Z+Y+J+H loops at r0 = 8 and 16 cm.

The paper's system (``keck2-paper``), noise-free, no optical-gain compensation: the same
configuration with only ``pyramid.bands`` changed (issue #2 closing figures). The sweep spec
(``specs/band_loops.yaml``) builds one calibrated system per band set and changes r0 by
:meth:`AOSystem.reset` (calibration does not depend on r0).
"""

from __future__ import annotations

import xarray as xr
import yaml

__all__ = ["analyse"]


def analyse(results: xr.Dataset) -> dict:
    """The table ``{"Z_r0_8": {...}, ...}``: K-band Strehl and residual per band set and r0."""
    table = {}
    base = yaml.safe_load(results.attrs["spec"])["base"]
    for bands in results["pyramid_bands"].values:
        for r0 in results["atmosphere_r0"].values:
            case = results.sel(pyramid_bands=bands, atmosphere_r0=r0, repeat=0)
            key = f"{str(bands).replace(',', '')}_r0_{r0 * 100:g}"
            table[key] = {
                "bands": str(bands).replace(",", ""),
                "r0_m": float(r0),
                "strehl_k": float(case["strehl_k"]),
                "strehl_k_marechal": float(case["strehl_k_marechal"]),
                "residual_rms_nm": float(case["residual_rms_nm"]),
                "frames": int(case["frames"]) if case["status"] == 0 else 0,
                "preset": base,
                "status": int(case["status"]),
            }
    return table
