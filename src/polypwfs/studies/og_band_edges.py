"""The paper's band-edge table (H13): rms over modes of g(band centre) - g(band edge).

Two sensors: the engine's polychromatic one (one modulation angle, 3 lambda/D at Z) and one
modulated at 3 lambda/D at every wavelength, as the paper's OG figures are ("a modulation of
3 lambda/D for each wavelength"). Fitting-error PSF, convolutional model, r0 = 8 and 16 cm. The
sweep spec (``specs/og_band_edges.yaml``) runs :func:`band_edge_task` once per sensor kind
(axis ``task.modulation``); no closed loop, no calibration.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..optical_gain.lut import FittingErrorGains, band_edge_rms
from ..optics.dm import DeformableMirror
from ..optics.modes import kl_basis
from ..optics.pupil import pupil_from_config
from ..spectral.bands import get_band

__all__ = ["band_edge_task", "analyse"]

R0S = (0.08, 0.16)
EDGES = ("min", "max")


def band_edge_task(cfg, params: dict) -> dict:
    """``band_edge_rms (band, r0, edge)`` for ``params["modulation"]`` in
    ``fixed_angle`` (one angle, the engine's sensor) or ``per_wavelength`` (3 lambda/D at each)."""
    kind = params["modulation"]
    if kind not in ("fixed_angle", "per_wavelength"):
        raise ValueError(f"task.modulation: must be fixed_angle or per_wavelength (got {kind!r})")
    pupil = pupil_from_config(cfg.telescope)
    basis = kl_basis(DeformableMirror.from_config(cfg.dm, cfg.telescope, pupil), R0S[-1], cfg.atmosphere.L0, cfg.dm.n_modes)
    if kind == "fixed_angle":
        rms = band_edge_rms(cfg, R0S, basis=basis).transpose("band", "r0", "edge")
        values, bands = rms.values, [str(b) for b in rms["band"].values]
    else:
        bands, rows = ["Z", "Y", "J", "H"], []
        for name in bands:
            band = get_band(name)
            g = np.array([
                FittingErrorGains(cfg.updated(**{"pyramid.modulation_wavelength": w}), [w], basis=basis).gains(list(R0S))[:, 0]
                for w in (band.start_m, band.centre_m, band.end_m)
            ])  # (3, n_r0, n_mode)
            rows.append(np.sqrt(np.mean((g[1] - g[[0, 2]]) ** 2, axis=-1)).T)  # (r0, edge)
        values = np.array(rows)
    da = xr.DataArray(values, dims=["band", "r0", "edge"], coords={"band": bands, "r0": list(R0S), "edge": list(EDGES)},
                      attrs={"long_name": "rms over modes of g(band centre) - g(band edge)"})
    return {"band_edge_rms": da}


def analyse(results: xr.Dataset) -> dict:
    """The table ``{kind: {band: {"8cm_min": ..., ...}}}``."""
    table = {}
    for kind in results["task_modulation"].values:
        rms = results["band_edge_rms"].sel(task_modulation=kind, repeat=0)
        table[str(kind)] = {
            str(b): {f"{r0 * 100:g}cm_{e}": float(rms.sel(band=b, r0=r0, edge=e)) for r0 in R0S for e in EDGES}
            for b in rms["band"].values
        }
    return table
