"""Figures of loop results (matplotlib; every function returns the Figure).

The module leaves the backend alone, so the figures show inline in a notebook; the
``polypwfs`` command, which only writes files, selects Agg (:func:`polypwfs.cli.main`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import xarray as xr
from matplotlib.ticker import MaxNLocator, NullFormatter

__all__ = [
    "plot_strehl",
    "plot_residual_rms",
    "plot_psf",
    "plot_frames",
    "plot_psd",
    "plot_og_ratios",
    "plot_r0_track",
]


def _running_mean(x: np.ndarray, n: int) -> np.ndarray:
    if x.size < n or n <= 1:
        return x
    c = np.cumsum(np.insert(np.nan_to_num(x), 0, 0.0))
    out = (c[n:] - c[:-n]) / n
    return np.concatenate([np.full(n - 1, np.nan), out])


def _legend_above(fig, ax, ncol: int | None = None) -> None:
    """Legend above the axes, outside the data (it never hides a curve)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside upper center", ncol=ncol or min(len(labels), 4), fontsize=8, frameon=False)


def plot_strehl(runs: Mapping[str, xr.Dataset], wavelength_um: float = 2.2):
    """Instantaneous (Marechal) Strehl at the metric wavelength vs time, one line per run.

    Thin lines: ``strehl_k`` of each frame; thick: its 25-frame running mean.
    """
    fig, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
    for label, tel in runs.items():
        t = tel["time"].values
        thin = ax.plot(t, tel["strehl_k"].values, lw=0.6, alpha=0.35)[0]
        ax.plot(t, _running_mean(tel["strehl_k"].values, 25), lw=1.5, label=label, color=thin.get_color())
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"Strehl ratio at {wavelength_um:.2f} µm")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    _legend_above(fig, ax)
    return fig


def plot_residual_rms(runs: Mapping[str, xr.Dataset]):
    """Residual wavefront rms [nm] vs time, one line per run."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
    for label, tel in runs.items():
        ax.plot(tel["time"].values, tel["residual_rms_nm"].values, lw=0.8, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("residual OPD rms [nm]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    _legend_above(fig, ax)
    return fig


def plot_psf(psfs: Mapping[str, np.ndarray] | np.ndarray, sampling: float, title: str = "long-exposure PSF"):
    """Log-scale PSFs in Strehl units (peak / diffraction peak), side by side; axes in lambda/D.

    ``psfs[label] = psf`` (one panel each, one shared colour bar), or a single array.
    """
    if not isinstance(psfs, Mapping):
        psfs = {title: psfs}
    n_panel = len(psfs)
    fig, axes = plt.subplots(1, n_panel, figsize=(3.9 * n_panel + 0.9, 4.0), squeeze=False, layout="constrained")
    for ax, (label, psf) in zip(axes[0], psfs.items()):
        n = psf.shape[-1]
        ext = (np.array([-n / 2, n / 2]) * sampling).tolist() * 2
        im = ax.imshow(np.log10(np.maximum(psf, 1e-7)), origin="lower", extent=ext, cmap="inferno", vmin=-6, vmax=0)
        ax.set_xlabel("λ/D")
        ax.set_ylabel("λ/D")
        ax.set_title(label, fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), label="log10 (PSF / diffraction peak)", shrink=0.9)
    return fig


def plot_frames(frames: np.ndarray, band_names: Sequence[str], unit: str = "photon counts"):
    """PWFS detector frames, one panel per colour band, each with its colour bar.

    ``frames`` (n_band, ny, nx) in ``unit`` per pixel (photon counts of one frame for a noisy
    run, expected counts for a noise-free one); the title gives each band's total.
    """
    nb = frames.shape[0]
    ncol = nb if nb <= 3 else int(np.ceil(nb / 2))
    nrow = int(np.ceil(nb / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 3.3 * nrow), squeeze=False, layout="constrained")
    for ax in axes.flat[nb:]:
        ax.set_visible(False)
    for ax, frame, name in zip(axes.flat, frames, band_names):
        im = ax.imshow(frame, origin="lower", cmap="viridis", interpolation="nearest")
        ax.set_title(f"{name}: {frame.sum():.4g} {unit}", fontsize=9)
        ax.set_xlabel("detector pixel x", fontsize=8)
        ax.set_ylabel("detector pixel y", fontsize=8)
        ax.tick_params(labelsize=7)
        bar = fig.colorbar(im, ax=ax, shrink=0.8)
        if np.array_equal(frame, np.round(frame)):  # photon counts: integer ticks
            bar.locator = MaxNLocator(integer=True)
            bar.update_ticks()
        bar.set_label(f"{unit} per pixel", fontsize=8)
        bar.ax.tick_params(labelsize=7)
    return fig


def plot_psd(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], cutoff: float | None = None):
    """Radially averaged residual PSDs, ``curves[label] = (f [1/m], psd)``."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
    for label, (f, p) in curves.items():
        ok = f > 0
        ax.loglog(f[ok], p[ok], label=label)
    if cutoff:
        ax.axvline(cutoff, color="k", ls=":", lw=1, label="DM cut-off")
    ax.set_xlabel("spatial frequency [m⁻¹]")
    ax.xaxis.set_minor_formatter(NullFormatter())  # less than a decade: minor labels overlap
    ax.set_ylabel("residual OPD PSD [m² / (m⁻¹)²]")
    ax.grid(alpha=0.3, which="both")
    _legend_above(fig, ax)
    return fig


def plot_og_ratios(measured: np.ndarray, expected: np.ndarray | None, band_names: Sequence[str]):
    """Optical-gain ratios per radial order: measured (solid, dots) vs expected (dashed).

    ``measured`` and ``expected`` have shape (n_band, n_radial_order); the last band is the
    reference (ratio 1).
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    orders = np.arange(measured.shape[-1])
    for i, name in enumerate(band_names):
        line = ax.plot(orders, measured[i], "o-", ms=3, lw=1.2, label=name)[0]
        if expected is not None:
            ax.plot(orders, expected[i], ls="--", lw=1.0, color=line.get_color())
    if expected is not None:
        ax.plot([], [], "k-", marker="o", ms=3, label="measured")
        ax.plot([], [], "k--", label="LUT at the true r0")
    ax.set_xlabel("radial order")
    ax.set_ylabel(f"optical-gain ratio to {band_names[-1]}")
    ax.grid(alpha=0.3)
    _legend_above(fig, ax, ncol=len(band_names) + 2)
    return fig


def plot_r0_track(time: np.ndarray, r0_est: np.ndarray, r0_true: float):
    """r0 estimated by the optical-gain tracker vs time."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    ax.plot(time, np.asarray(r0_est) * 100, "o-", ms=3, label="tracked (fit on the OG look-up table)")
    ax.axhline(r0_true * 100, color="k", ls="--", lw=1, label="true (simulated)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("r0 at 500 nm [cm]")
    ax.grid(alpha=0.3)
    _legend_above(fig, ax)
    return fig
