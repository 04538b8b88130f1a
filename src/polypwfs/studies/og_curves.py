"""Optical gains versus mode for Z, Y, J and H at r0 = 8 and 16 cm (the paper's OG figures, H4).

Convolutional model of the configuration's pyramid (Chambouleyron et al. 2020) with the
fitting-error PSF of its controlled modes (:class:`~polypwfs.optical_gain.lut.FittingErrorGains`,
``docs/optical-gains.md``), at the centre of each band of ``pyramid.bands``. Two sensors (axis
``task.modulation``): ``fixed_angle``, the engine's polychromatic sensor (one modulation angle,
3 lambda/D at the shortest band, the paper's Table "Simulation parameters"), and
``per_wavelength``, 3 lambda/D at every wavelength (the paper's Sec. 2 examples). No closed loop,
no calibration: :func:`og_curves_task` evaluates both r0 at once.

Headline (:func:`analyse`): per sensor, the mean optical gain of the low-order modes (radial
order <= 3 of the package's KL ordering, :func:`~polypwfs.optics.modes.radial_order_of_mode`:
the first 10 modes) and of all modes, per band and r0; whether those means increase with
wavelength and with r0; and the fraction of the (mode, r0) and (mode, band) pairs for which the
gain itself does.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..optical_gain.lut import FittingErrorGains
from ..optics.dm import DeformableMirror
from ..optics.modes import kl_basis, radial_order_of_mode
from ..optics.pupil import pupil_from_config
from ..spectral.bands import resolve_bands
from .claims import Verdict, claim

__all__ = ["og_curves_task", "analyse", "plot", "judge_h4", "R0S", "LOW_ORDER_MAX", "KINDS"]

R0S = (0.08, 0.16)
"""Fried parameters [m at 500 nm] of the paper's OG figures."""

LOW_ORDER_MAX = 3
"""Highest radial order of the "low-order modes" of the headline (modes 0-9)."""

KINDS = ("fixed_angle", "per_wavelength")


def og_curves_task(cfg, params: dict) -> dict:
    """``optical_gain (r0, band, mode)`` at the band centres of ``cfg.pyramid.bands``.

    ``params["modulation"]``: ``fixed_angle`` (``pyramid.modulation`` lambda/D at the sensor's
    reference wavelength, the same angle at every band) or ``per_wavelength``
    (``pyramid.modulation`` lambda/D at each band's centre).
    """
    kind = params["modulation"]
    if kind not in KINDS:
        raise ValueError(f"task.modulation: must be {' or '.join(KINDS)} (got {kind!r})")
    bands = resolve_bands(cfg.pyramid.bands, colour_case=cfg.pyramid.colour_case)
    centres = np.array([b.centre_m for b in bands])
    pupil = pupil_from_config(cfg.telescope)
    basis = kl_basis(DeformableMirror.from_config(cfg.dm, cfg.telescope, pupil), R0S[-1], cfg.atmosphere.L0, cfg.dm.n_modes)
    if kind == "fixed_angle":
        g = FittingErrorGains(cfg, centres, basis=basis).gains(list(R0S))  # (r0, band, mode)
    else:
        g = np.stack([
            FittingErrorGains(cfg.updated(**{"pyramid.modulation_wavelength": float(w)}), [w], basis=basis).gains(list(R0S))[:, 0]
            for w in centres
        ], axis=1)
    da = xr.DataArray(g, dims=["r0", "band", "mode"],
                      coords={"r0": list(R0S), "band": [b.name for b in bands], "mode": np.arange(g.shape[-1])},
                      attrs={"long_name": "optical gain (convolutional model, fitting-error PSF)", "units": "1"})
    return {"optical_gain": da, "band_wavelength_m": xr.DataArray(centres, dims=["band"], coords={"band": da["band"].values},
                                                                  attrs={"units": "m"})}


def _r0_key(r0: float) -> str:
    return f"{r0 * 100:g}cm"


def _gains(results: xr.Dataset, kind: str) -> xr.DataArray:
    return results["optical_gain"].sel(task_modulation=kind, repeat=0)


def analyse(results: xr.Dataset) -> dict:
    """Low-order and all-mode mean gains per sensor, band and r0, and the monotonicity checks."""
    table: dict = {"low_order_modes": f"radial order <= {LOW_ORDER_MAX}", "r0_m": list(R0S)}
    for kind in results["task_modulation"].values:
        g = _gains(results, str(kind))
        low = radial_order_of_mode(g["mode"].values) <= LOW_ORDER_MAX
        table["n_low_order_modes"] = int(low.sum())
        bands = [str(b) for b in g["band"].values]
        g_low = g.isel(mode=np.flatnonzero(low)).mean("mode")  # (r0, band)
        g_all = g.mean("mode")
        lam_rising = np.diff(g_low.values, axis=1) > 0  # (r0, band - 1)
        r0_rising = np.diff(g_low.sel(r0=list(R0S)).values, axis=0) > 0  # (r0 - 1, band)
        per_mode_lam = np.diff(g.values, axis=1) > 0
        per_mode_r0 = np.diff(g.values, axis=0) > 0
        table[str(kind)] = {
            "mean_og_low_order": {_r0_key(r): {b: float(g_low.sel(r0=r, band=b)) for b in bands} for r in R0S},
            "mean_og_all_modes": {_r0_key(r): {b: float(g_all.sel(r0=r, band=b)) for b in bands} for r in R0S},
            "low_order_increases_with_wavelength": {_r0_key(r): bool(lam_rising[i].all()) for i, r in enumerate(R0S)},
            "low_order_increases_with_r0": {b: bool(r0_rising[:, j].all()) for j, b in enumerate(bands)},
            "fraction_modes_increasing_with_wavelength": float(per_mode_lam.mean()),
            "fraction_modes_increasing_with_r0": float(per_mode_r0.mean()),
        }
    return table


def plot(results: xr.Dataset):
    """Optical gain vs KL mode index, one curve per band, one panel per r0 (the paper's OG
    figures); solid: the engine's sensor (one modulation angle), dashed: 3 lambda/D at every
    wavelength."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(R0S), figsize=(10, 3.8), sharey=True, layout="constrained")
    kinds = [str(k) for k in results["task_modulation"].values]
    style = {"fixed_angle": "-", "per_wavelength": "--"}
    for ax, r0 in zip(axes, R0S):
        for kind in kinds:
            g = _gains(results, kind).sel(r0=r0)
            lam = results["band_wavelength_m"].sel(task_modulation=kind, repeat=0)
            for i, band in enumerate(g["band"].values):
                label = f"{band} ({float(lam.sel(band=band)) * 1e6:.2f} µm)" if kind == kinds[0] else None
                ax.plot(g["mode"].values + 1, g.sel(band=band).values, style.get(kind, ":"), color=f"C{i}", lw=1.2, label=label)
        ax.set_title(f"r0 = {r0 * 100:g} cm")
        ax.set_xlabel("KL mode index")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("optical gain")
    axes[0].set_ylim(0, 1.05)
    axes[0].legend(fontsize=8, title="solid: one modulation angle\ndashed: 3 λ/D at each λ", title_fontsize=7)
    return fig


@claim(
    "H4",
    studies=("og_curves",),
    paper="Optical gains (convolutional model, fitting-error PSF) are smaller at shorter wavelength and smaller r0; "
          "Z-band OG < 0.5 for the lower-order modes at r0 = 8 cm (OG figures)",
    thresholds="on the engine's sensor (one modulation angle, 3 lambda/D at Z), mean gain of the modes of radial order "
               "<= 3: reproduced: it increases Z < Y < J < H at 8 and 16 cm, is larger at 16 cm than at 8 cm in every "
               "band, and Z at 8 cm < 0.5; partly: both directions hold but 0.5 <= Z(8 cm) < 0.6, or Z(8 cm) < 0.5 and "
               "only one direction holds; otherwise not reproduced",
)
def judge_h4(headlines: dict[str, dict]) -> Verdict:
    h = headlines["og_curves"]["fixed_angle"]
    z8 = float(h["mean_og_low_order"]["8cm"]["Z"])
    by_lambda = all(h["low_order_increases_with_wavelength"].values())
    by_r0 = all(h["low_order_increases_with_r0"].values())
    numbers = {"og_low_order_Z_8cm": z8, "og_low_order_H_8cm": float(h["mean_og_low_order"]["8cm"]["H"]),
               "og_low_order_Z_16cm": float(h["mean_og_low_order"]["16cm"]["Z"]),
               "increases_with_wavelength": int(by_lambda), "increases_with_r0": int(by_r0)}
    notes = [f"Z band, r0 = 8 cm, radial orders <= 3: mean OG {z8:.2f} (paper: < 0.5)"]
    if by_lambda and by_r0 and z8 < 0.5:
        status = "reproduced"
    elif (by_lambda and by_r0 and z8 < 0.6) or (z8 < 0.5 and (by_lambda or by_r0)):
        status = "partly"
    else:
        status = "not reproduced"
    if not by_lambda:
        notes.append("the low-order gain does not increase with wavelength at every r0")
    if not by_r0:
        notes.append("the low-order gain does not increase with r0 in every band")
    return Verdict(status, numbers, notes)
