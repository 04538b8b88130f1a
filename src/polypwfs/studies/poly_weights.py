"""Polychromatic reconstruction weights and their propagated photon noise (the paper's Fig. polyRecon, H6).

A diffraction-limited polychromatic PWFS with three bands (the spec's ``pyramid.bands``: Z, J,
H, one wavelength each, one modulation angle: 3 lambda/D at Z), the same number of photons in
every band (axis ``task.photons_per_band``, the paper's 1000). :func:`poly_weights_task` builds
and calibrates the engine's sensor (one push-pull for all bands) and propagates the photon noise
through its per-band reconstructors ``R_b = IM_b^+``
(:func:`~polypwfs.studies.noise_vs_wavelength.system_noise_variance`; optical gains 1):

    sigma^2_b,i = [R_b C_n,b R_b^T]_ii,                   each band alone
    sigma^2_poly,i = sum_b w_b,i^2 sigma^2_b,i           equal weights w = 1/3, or
    w_b,i = sigma^-2_b,i / sum_b sigma^-2_b,i            the optimal weights (paper Eq. for w)

(:mod:`polypwfs.reconstruction.noise`), in m^2 of OPD, the bands' noises being independent (each
photon is detected in one band). The paper's ``1 / (s^2 N)`` is kept alongside.

Headline (:func:`analyse`): the total noise ``sqrt(sum_i sigma^2_i)`` [nm] of Z, J, H alone, of
equal and of optimal weights, and the ratios optimal / equal and equal / best single band.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..reconstruction.noise import combined_variance, equal_weights, optimal_weights
from ..simulation.loop import build
from .claims import Verdict, claim
from .noise_vs_wavelength import system_noise_variance

__all__ = ["poly_weights_task", "analyse", "plot", "judge_h6", "COMBINATIONS"]

COMBINATIONS = ("equal", "optimal")
"""The polychromatic reconstructions, after the single bands."""


def _combine(var_band: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows: every band alone, equal weights, optimal weights (n_band + 2, n_mode); and the
    optimal weights (n_band, n_mode)."""
    w_opt = optimal_weights(var_band)
    w_eq = equal_weights(*var_band.shape)
    return np.concatenate([var_band, combined_variance(w_eq, var_band)[None], combined_variance(w_opt, var_band)[None]]), w_opt


def poly_weights_task(cfg, params: dict) -> dict:
    """Noise per mode of each band alone and of the two weightings, ``params["photons_per_band"]``
    photons per frame in every band, diffraction-limited."""
    photons = float(params["photons_per_band"])
    if not (photons > 0 and np.isfinite(photons)):
        raise ValueError(f"task.photons_per_band: must be a positive number of photons per frame (got {photons:g})")
    system = build(cfg, n_threads=1)
    bands = list(system.band_names)
    if len(bands) < 2:
        raise ValueError(f"pyramid.bands: a polychromatic reconstruction needs at least 2 bands (got {', '.join(bands)})")
    exact, paper = system_noise_variance(system, photons)  # (1, n_band, n_mode) each
    var, w_opt = _combine(exact[0])
    var_paper, _ = _combine(paper[0])
    names = bands + list(COMBINATIONS)
    coords = {"reconstruction": names, "mode": np.arange(system.n_modes)}
    dims = ["reconstruction", "mode"]
    return {
        "noise_variance_m2": xr.DataArray(var, dims=dims, coords=coords, attrs={
            "units": "m2", "long_name": "photon-noise variance per mode, R C_n R^T (combined: sum w^2 sigma^2)"}),
        "noise_variance_paper_m2": xr.DataArray(var_paper, dims=dims, coords=coords, attrs={
            "units": "m2", "long_name": "photon-noise variance per mode, 1 / (s^2 N) (paper Eq. variance)"}),
        "optimal_weight": xr.DataArray(w_opt, dims=["band", "mode"], coords={"band": bands, "mode": coords["mode"]},
                                       attrs={"units": "1", "long_name": "noise-optimal band weight"}),
        "noise_rms_m": xr.DataArray(np.sqrt(var.sum(-1)), dims=["reconstruction"], coords={"reconstruction": names},
                                    attrs={"units": "m"}),
        "noise_rms_paper_m": xr.DataArray(np.sqrt(var_paper.sum(-1)), dims=["reconstruction"],
                                          coords={"reconstruction": names}, attrs={"units": "m"}),
        "band_wavelength_m": xr.DataArray(system.interaction.wavelengths, dims=["band"], coords={"band": bands},
                                          attrs={"units": "m"}),
    }


def _first(results: xr.Dataset, name: str) -> xr.DataArray:
    return results[name].isel(task_photons_per_band=0, repeat=0)


def analyse(results: xr.Dataset) -> dict:
    """Total noise [nm] of each reconstruction and the two ratios the claim is about."""
    table: dict = {"photons_per_band": float(results["task_photons_per_band"].values[0])}
    bands = [str(b) for b in _first(results, "optimal_weight")["band"].values]
    for key, var in (("noise_rms_nm", "noise_rms_m"), ("noise_rms_nm_paper_formula", "noise_rms_paper_m")):
        rms = _first(results, var)
        table[key] = {str(r): float(rms.sel(reconstruction=r)) * 1e9 for r in rms["reconstruction"].values}
    rms = table["noise_rms_nm"]
    best = min(bands, key=lambda b: rms[b])
    w = _first(results, "optimal_weight")
    n_low = max(1, w.sizes["mode"] // 10)
    table.update({
        "best_single_band": best,
        "optimal_over_equal": rms["optimal"] / rms["equal"],
        "equal_over_best_single": rms["equal"] / rms[best],
        "optimal_weight_mean_low_modes": {b: float(w.sel(band=b).isel(mode=slice(0, n_low)).mean()) for b in bands},
        "optimal_weight_mean_high_modes": {b: float(w.sel(band=b).isel(mode=slice(-n_low, None)).mean()) for b in bands},
        "weight_mode_ranges": f"low: modes 0-{n_low - 1}, high: the last {n_low} modes",
    })
    return table


def plot(results: xr.Dataset):
    """The paper's Fig. polyRecon: (a) the optimal weight of each band vs mode; (b) the rms
    wavefront error due to photon noise per mode [nm] of each band alone and of the two
    polychromatic reconstructions."""
    import matplotlib.pyplot as plt

    fig, (ax_w, ax_n) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True, layout="constrained")
    w = _first(results, "optimal_weight")
    var = _first(results, "noise_variance_m2")
    rms = _first(results, "noise_rms_m")
    modes = w["mode"].values + 1
    for i, band in enumerate(w["band"].values):
        ax_w.plot(modes, w.sel(band=band).values, color=f"C{i}", lw=1.2, label=str(band))
    ax_w.set_ylabel("reconstruction weight")
    ax_w.set_ylim(0, 1)
    ax_w.grid(alpha=0.3)
    ax_w.legend(fontsize=8, title="optimal weights", title_fontsize=8)
    styles = {"equal": ("k", "--"), "optimal": ("k", "-")}
    for i, rec in enumerate(var["reconstruction"].values):
        color, ls = styles.get(str(rec), (f"C{i}", "-"))
        ax_n.plot(modes, np.sqrt(var.sel(reconstruction=rec).values) * 1e9, color=color, ls=ls, lw=1.0,
                  label=f"{rec}{' weights' if rec in COMBINATIONS else ''} ({float(rms.sel(reconstruction=rec)) * 1e9:.1f} nm)")
    ax_n.set_xscale("log")
    ax_n.set_yscale("log")
    ax_n.set_xlabel("KL mode index")
    ax_n.set_ylabel("rms error due to photon noise [nm]")
    ax_n.grid(alpha=0.3, which="both")
    ax_n.legend(fontsize=8, title=f"{float(results['task_photons_per_band'].values[0]):g} photons per band",
                title_fontsize=8)
    return fig


@claim(
    "H6",
    studies=("poly_weights",),
    paper="Optimal polychromatic weights lower the propagated noise below equal weights, which is below any single "
          "band (Z, J, H, 1000 photons per band, diffraction-limited; Fig. polyRecon)",
    thresholds="total noise through the engine's reconstructors: reproduced: optimal < equal < the best single band; "
               "partly: optimal < the best single band <= equal; otherwise not reproduced",
)
def judge_h6(headlines: dict[str, dict]) -> Verdict:
    h = headlines["poly_weights"]
    rms = h["noise_rms_nm"]
    singles = {k: v for k, v in rms.items() if k not in COMBINATIONS}
    best = min(singles, key=singles.get)
    opt, eq, single = rms["optimal"], rms["equal"], singles[best]
    numbers = {f"noise_rms_{k}_nm": float(v) for k, v in rms.items()}
    notes = [f"optimal {opt:.1f} nm, equal {eq:.1f} nm, best single band {best} {single:.1f} nm"]
    if opt < eq < single:
        status = "reproduced"
    elif opt < single <= eq:
        status = "partly"
        notes.append("equal weights are not better than the best single band")
    else:
        status = "not reproduced"
    return Verdict(status, numbers, notes)
