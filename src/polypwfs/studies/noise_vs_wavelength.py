"""Propagated photon noise versus wavelength, diffraction-limited and under fitting error (H5).

The paper's Fig. "noiProp": total rms wavefront error due to photon noise of a monochromatic
PWFS at wavelengths from 0.8 to 1.8 um, with the same number of photons (1000 per frame) at
every wavelength, for a diffraction-limited PSF (optical gains 1) and for the AO-corrected PSF
of r0 = 16, 8 and 5 cm (the optical gains of the look-up table applied to the IM, paper Eq. dI).

One case per wavelength (axis ``task.wavelength_nm``): :func:`noise_task` builds and calibrates
the engine's sensor at that single wavelength (``pyramid.bands: [<nm>nm]``, a monochromatic band;
the modulation angle is the spec's ``pyramid.modulation_wavelength``, the same at every
wavelength, as one modulation mirror gives), builds the OG look-up table of that sensor at the
three r0, and propagates the photon noise through the engine's reconstructor ``R = IM^+``:

    sigma^2_i(lambda, r0) = [R C_n R^T]_ii / g_i(lambda, r0)^2,   C_n = diag(I0) / N

(:func:`~polypwfs.reconstruction.noise.propagated_noise_variance`, the noise of the
OG-compensated modal coefficients, in m^2 of OPD since ``R`` reconstructs metres), and also the
paper's Eq. variance ``1 / (s^2 N)`` with ``s = || g IM / sqrt(I0) ||`` (a lower bound of the
former, ``docs/noise-and-weights.md``). The total is ``sqrt(sum_i sigma^2_i)`` over the
controlled modes.

Headline (:func:`analyse`): the total noise [nm] per r0 and wavelength, and the wavelength of
minimum noise for each r0 (the sampled minimum, and the vertex of a parabola through it and its
neighbours).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..optical_gain.lut import build_lut
from ..reconstruction.noise import (
    phase_variance_to_opd,
    photon_noise_sensitivity,
    photon_noise_variance,
    propagated_noise_variance,
)
from ..simulation.loop import build
from .claims import Verdict, claim

__all__ = ["noise_task", "system_noise_variance", "analyse", "plot", "judge_h5", "R0S", "PHOTONS"]

R0S = (np.inf, 0.16, 0.08, 0.05)
"""Fried parameters [m at 500 nm]; ``inf``: diffraction-limited (optical gains 1)."""

PHOTONS = 1000.0
"""Photons per frame at every wavelength (the paper's N_photons = 1000)."""


def system_noise_variance(system, photons, optical_gains=None) -> tuple[np.ndarray, np.ndarray]:
    """Photon-noise variance [m^2 OPD] of each band's OG-compensated modal coefficients.

    Parameters
    ----------
    system : AOSystem
        A built (calibrated) system: its reconstructors, IMs and reference frames are used.
    photons : float or ndarray, shape (n_band,)
        Photons per frame per band.
    optical_gains : ndarray, shape (n_case, n_band, n_mode), optional
        Gains for ``n_case`` operating conditions (default: one, the calibration state g = 1).

    Returns
    -------
    exact : ndarray, shape (n_case, n_band, n_mode)
        ``[R C_n R^T]_ii / g^2`` through the engine's reconstructors.
    paper : ndarray, shape (n_case, n_band, n_mode)
        The paper's ``1 / (s^2 N)`` with ``s = || g IM / sqrt(I0) ||`` (Eq. variance, Eq. dI).
    """
    sensor = system.sensor
    # the IMs and reconstructors act on the per-photon signal I / sum(I) - I0 / sum(I0): I0 per photon too
    i0 = sensor.reference_frames[:, sensor.signal.valid]  # (n_band, n_signal) [counts]
    i0 = i0 / i0.sum(axis=-1, keepdims=True)
    n_band, n_mode = len(system.band_names), system.n_modes
    g = np.ones((1, n_band, n_mode)) if optical_gains is None else np.asarray(optical_gains, dtype=float)
    photons = np.broadcast_to(np.asarray(photons, dtype=float), (n_band,))
    im_rad = system.interaction.per_radian()
    exact, paper = np.empty(g.shape), np.empty(g.shape)
    for k, gk in enumerate(g):  # a handful of conditions; each call is vectorised over bands and modes
        exact[k] = propagated_noise_variance(system.reconstructor, i0, photons, gk)
        var_rad = photon_noise_variance(photon_noise_sensitivity(im_rad, i0, gk), photons)
        paper[k] = phase_variance_to_opd(var_rad, system.interaction.wavelengths)
    return exact, paper


def noise_task(cfg, params: dict) -> dict:
    """Noise per mode and total, for every r0 of :data:`R0S`, of the sensor at
    ``params["wavelength_nm"]``."""
    nm = float(params["wavelength_nm"])
    if not (100.0 < nm < 20000.0):
        raise ValueError(f"task.wavelength_nm: must lie between 100 and 20000 nm (got {nm:g})")
    cfg = cfg.updated(**{"pyramid.bands": [f"{nm:.6g}nm"], "pyramid.wavelengths_per_band": 1})
    system = build(cfg, n_threads=1)
    finite = sorted(r for r in R0S if np.isfinite(r))
    lut = build_lut(system.config, finite, basis=system.basis)["optical_gain"].isel(band=0)  # (r0, mode)
    g = np.stack([np.ones(system.n_modes) if not np.isfinite(r) else lut.sel(r0=r).values for r in R0S])
    exact, paper = system_noise_variance(system, PHOTONS, g[:, None, :])
    coords = {"r0": list(R0S), "mode": np.arange(system.n_modes)}
    dims = ["r0", "mode"]
    return {
        "optical_gain": xr.DataArray(g, dims=dims, coords=coords, attrs={"units": "1", "long_name": "optical gain (LUT)"}),
        "noise_variance_m2": xr.DataArray(exact[:, 0], dims=dims, coords=coords, attrs={
            "units": "m2", "long_name": "photon-noise variance of the OG-compensated modes, R C_n R^T / g^2"}),
        "noise_variance_paper_m2": xr.DataArray(paper[:, 0], dims=dims, coords=coords, attrs={
            "units": "m2", "long_name": "photon-noise variance 1 / (s^2 N), paper Eq. variance"}),
        "noise_rms_m": xr.DataArray(np.sqrt(exact[:, 0].sum(-1)), dims=["r0"], coords={"r0": list(R0S)}, attrs={"units": "m"}),
        "noise_rms_paper_m": xr.DataArray(np.sqrt(paper[:, 0].sum(-1)), dims=["r0"], coords={"r0": list(R0S)}, attrs={"units": "m"}),
        "modulation_lambda_over_d": float(system.sensor.pyramid.modulation_radii[0]),
        "photons": PHOTONS,
    }


def _r0_key(r0: float) -> str:
    return "inf" if not np.isfinite(r0) else f"{r0 * 100:g}cm"


def minimum_wavelength(wavelengths: np.ndarray, noise: np.ndarray) -> tuple[float, float]:
    """Wavelength of minimum noise: the sampled minimum, and the vertex of the parabola through
    it and its two neighbours (the sampled one at either end of the range)."""
    lam, y = np.asarray(wavelengths, float), np.asarray(noise, float)
    k = int(np.nanargmin(y))
    if 0 < k < lam.size - 1:
        a, b, _ = np.polyfit(lam[k - 1 : k + 2], y[k - 1 : k + 2], 2)
        vertex = float(np.clip(-b / (2 * a), lam[k - 1], lam[k + 1])) if a > 0 else float(lam[k])
    else:
        vertex = float(lam[k])
    return float(lam[k]), vertex


def analyse(results: xr.Dataset) -> dict:
    """Total noise [nm] per r0 and wavelength; the wavelength of minimum noise per r0."""
    lam = results["task_wavelength_nm"].values.astype(float)
    table: dict = {"photons_per_frame": PHOTONS, "wavelengths_nm": lam.tolist(),
                   "modulation_lambda_over_d": results["modulation_lambda_over_d"].isel(repeat=0).values.tolist()}
    for name, var in (("", "noise_rms_m"), ("_paper_formula", "noise_rms_paper_m")):
        rms = results[var].isel(repeat=0)  # (wavelength, r0)
        table[f"noise_rms_nm{name}"] = {_r0_key(r): (rms.sel(r0=r).values * 1e9).tolist() for r in rms["r0"].values}
        minima = {_r0_key(r): minimum_wavelength(lam, rms.sel(r0=r).values) for r in rms["r0"].values}
        table[f"lambda_min_nm{name}"] = {k: v[0] for k, v in minima.items()}
        table[f"lambda_min_interpolated_nm{name}"] = {k: v[1] for k, v in minima.items()}
    return table


def plot(results: xr.Dataset):
    """Total rms wavefront error due to photon noise [nm] vs wavelength [µm], one curve per r0
    (the paper's Fig. noiProp); dotted: the paper's formula 1/(s^2 N)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    lam = results["task_wavelength_nm"].values / 1e3
    for i, r0 in enumerate(results["r0"].values):
        label = "diffraction limited" if not np.isfinite(r0) else f"r0 = {r0 * 100:g} cm"
        y = results["noise_rms_m"].isel(repeat=0).sel(r0=r0).values * 1e9
        ax.plot(lam, y, "o-", color=f"C{i}", ms=3, label=label)
        ax.plot(lam, results["noise_rms_paper_m"].isel(repeat=0).sel(r0=r0).values * 1e9, ":", color=f"C{i}", lw=1)
        k = int(np.nanargmin(y))
        ax.plot(lam[k], y[k], "v", color=f"C{i}", ms=8)
    ax.set_xlabel("wavelength [µm]")
    ax.set_ylabel("total rms error due to photon noise [nm]")
    ax.set_title(f"N = {PHOTONS:g} photons per frame (▼ minimum; dotted: 1/(s²N))", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


@claim(
    "H5",
    studies=("noise_vs_wavelength",),
    paper="Propagated photon noise (1000 photons per frame at every wavelength, 0.8-1.8 um): diffraction-limited PSF "
          "-> least noise at the shortest wavelength; as r0 shrinks, the wavelength of minimum noise moves to longer "
          "wavelengths (Fig. noiProp)",
    thresholds="sampled wavelength of minimum total noise (exact propagation through the engine's reconstructor): "
               "reproduced: at the shortest wavelength when diffraction-limited, and non-decreasing from r0 = inf to "
               "16, 8, 5 cm with 5 cm > inf; partly: 5 cm > inf but one of the other two conditions fails; otherwise "
               "not reproduced",
)
def judge_h5(headlines: dict[str, dict]) -> Verdict:
    h = headlines["noise_vs_wavelength"]
    lam_min = h["lambda_min_nm"]
    shortest = min(h["wavelengths_nm"])
    order = [lam_min[k] for k in ("inf", "16cm", "8cm", "5cm")]
    at_shortest = lam_min["inf"] == shortest
    moves = order[-1] > order[0]
    monotone = all(b >= a for a, b in zip(order, order[1:]))
    numbers = {f"lambda_min_{k}_nm": float(v) for k, v in lam_min.items()}
    notes = ["minimum wavelength inf / 16 / 8 / 5 cm: " + " / ".join(f"{v:g}" for v in order) + " nm"]
    if at_shortest and monotone and moves:
        status = "reproduced"
    elif moves:
        status = "partly"
        if not at_shortest:
            notes.append(f"diffraction-limited minimum at {lam_min['inf']:g} nm, not at the shortest {shortest:g} nm")
        if not monotone:
            notes.append("the minimum does not move monotonically with r0")
    else:
        status = "not reproduced"
        notes.append("the minimum at r0 = 5 cm is not at a longer wavelength than diffraction-limited")
    return Verdict(status, numbers, notes)
