"""The flattened pyramid (Fauvarque et al. 2017, the paper's ``fauvarque_general_2017``): a
pyramid of small apex angle whose four pupil images overlap (issue #10, item 7).

The face slope is ``flattening`` times the nominal one (``c = flattening (n_pixels + gap) /
(2 n_pixels)`` pupil diameters); below ``n_pixels / (n_pixels + gap)`` the images overlap and
interfere, and only the full-frame intensity signal applies (slopes need separated images).
For each flattening, with one band (H) and with four (Z, Y, J, H jointly, a quarter of the
photons each, one wavelength per band):

* sensitivity ``1 / sqrt(var N)`` of every KL mode (exact propagation,
  :mod:`polypwfs.studies.pwfs_response`), relative to the 4-face pyramid (``flattening = 1``);
* linearity: a probe mode poked alone from 0 to ``max_amplitude``, reconstructed by the
  calibrated joint least-squares reconstructor; the linear range is the largest amplitude at
  which the probe's estimate stays within 20% of the truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ..spectral.bands import get_band
from ..wfs.pyramid import PyramidSignal
from . import register
from .goals import beyond
from .products import write_products
from .pupil_dispersion import AMPLITUDE, _pyramid, _setup
from .pwfs_response import BandedPyramid, modal_noise, response_curve, signal_jacobian

__all__ = ["flattened_pyramid", "flattened_cases", "headline", "linear_range"]

FLATTENING = (1.0, 0.6, 0.4, 0.25)
BAND_SETS = {"H": ("H",), "ZYJH": ("Z", "Y", "J", "H")}


def linear_range(amplitudes: np.ndarray, estimate: np.ndarray, tolerance: float = 0.2) -> float:
    """Largest amplitude up to which ``|estimate / amplitude - 1| <= tolerance`` holds at every
    amplitude [same unit as ``amplitudes``]; ``amplitudes`` increasing, the first may be 0."""
    ok = np.abs(estimate[amplitudes > 0] / amplitudes[amplitudes > 0] - 1) <= tolerance
    a = amplitudes[amplitudes > 0]
    bad = np.flatnonzero(~ok)
    return float(a[-1] if bad.size == 0 else (a[bad[0] - 1] if bad[0] > 0 else 0.0))


def flattened_cases(size: str = "ci", flattening: tuple[float, ...] = FLATTENING, max_amplitude: float = 400e-9,
                    n_amplitudes: int = 9) -> xr.Dataset:
    """Sensitivity and linearity vs flattening for one and four bands (module docstring)."""
    s, cfg, pupil, basis = _setup(size)
    maps = basis.maps()
    probes = np.array([0, basis.n_modes // 4, basis.n_modes // 2])
    amps = np.linspace(0.0, max_amplitude, n_amplitudes)
    sens = np.zeros((len(BAND_SETS), len(flattening), basis.n_modes))
    curves = np.zeros((len(BAND_SETS), len(flattening), probes.size, amps.size))
    ranges = np.zeros((len(BAND_SETS), len(flattening), probes.size))
    overlap = np.zeros(len(flattening), bool)
    for b, bands in enumerate(BAND_SETS.values()):
        wl = np.array([get_band(n).centre_m for n in bands])
        for f, flat in enumerate(flattening):
            pyr = _pyramid(pupil, wl, s["n_pixels"], flattening=flat)
            overlap[f] = pyr.images_overlap
            bp = BandedPyramid(pyr, np.arange(wl.size), np.ones(wl.size))
            ref = bp.frames(np.zeros((1,) + pupil.shape))[0]
            sig = PyramidSignal(pyr, ref, kind="intensities")
            im = bp.interaction(maps, AMPLITUDE, sig)  # (n_band, n_signal, n_mode)
            jac = [signal_jacobian(sig, ref[k]) for k in range(wl.size)]
            var = modal_noise(list(im), jac, [r.ravel() for r in ref], np.full(wl.size, 1.0 / wl.size))
            sens[b, f] = 1.0 / np.sqrt(var)
            rec = np.linalg.pinv(im.reshape(-1, basis.n_modes), rcond=1e-6)
            c = response_curve(bp, sig, rec, maps[probes], amps)  # (n_probe, n_amp, n_mode)
            curves[b, f] = c[np.arange(probes.size), :, probes]
            ranges[b, f] = [linear_range(amps, curves[b, f, p]) for p in range(probes.size)]
    return xr.Dataset(
        {
            "sensitivity": (("bands", "flattening", "mode"), sens, {"units": "m^-1"}),
            "relative_sensitivity": (("bands", "flattening", "mode"), sens / sens[:, :1], {"long_name": "vs the 4-face pyramid"}),
            "response": (("bands", "flattening", "probe", "amplitude"), curves, {"units": "m rms"}),
            "linear_range": (("bands", "flattening", "probe"), ranges, {"units": "m rms", "long_name": "within 20%"}),
            "images_overlap": (("flattening",), overlap),
            "radial_order": (("mode",), basis.radial_order),
        },
        coords={"bands": list(BAND_SETS), "flattening": list(flattening), "mode": np.arange(basis.n_modes),
                "probe": probes, "amplitude": amps},
        attrs={"n_pixels": s["n_pixels"], "modulation_lambda_over_d_at_Z": 3.0},
    )


def headline(ds: xr.Dataset) -> dict:
    order = ds.radial_order.values
    lo, hi = order <= np.quantile(order, 1 / 3), order >= np.quantile(order, 2 / 3)
    out = {}
    for b in ds.bands.values:
        for f in ds.flattening.values:
            rel = ds.relative_sensitivity.sel(bands=b, flattening=f).values
            out[f"{b}_flattening{f:g}"] = {
                "images_overlap": bool(ds.images_overlap.sel(flattening=f)),
                "low_order_relative_sensitivity": float(rel[lo].mean()),
                "high_order_relative_sensitivity": float(rel[hi].mean()),
                "linear_range_nm": {int(p): float(ds.linear_range.sel(bands=b, flattening=f, probe=p)) * 1e9 for p in ds.probe.values},
            }
    return out


def _figure(ds: xr.Dataset):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for b, ls in zip(ds.bands.values, ("-", "--")):
        for f in ds.flattening.values[1:]:
            ax[0].plot(ds.mode, ds.relative_sensitivity.sel(bands=b, flattening=f), ls, label=f"{b}, flattening {f:g}")
        for f in ds.flattening.values:
            p = ds.probe.values[1]
            ax[1].plot(ds.amplitude * 1e9, ds.response.sel(bands=b, flattening=f, probe=p) * 1e9, ls, label=f"{b}, {f:g}")
    ax[1].plot(ds.amplitude * 1e9, ds.amplitude * 1e9, "k:", lw=0.8)
    ax[0].set(xlabel="KL mode", ylabel="sensitivity / 4-face pyramid", title="flattened pyramid: sensitivity")
    ax[1].set(xlabel="probe amplitude [nm rms]", ylabel="reconstructed [nm rms]", title=f"linearity, KL mode {int(ds.probe.values[1])}")
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


@register("flattened_pyramid")
def flattened_pyramid(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """Write results.nc, figure.png and headline.json into ``out``."""
    ds = flattened_cases(size)
    if progress:
        progress("flattened_pyramid", 1, 1)
    return write_products(out, ds, headline(ds), _figure(ds))


# --------------------------------------------------------------------------- in the reproduction report
@beyond("flattened_pyramid", title="The flattened pyramid: overlapping pupil images (Fauvarque et al. 2017)",
        issue="Item 7 (paper Sec. 2): a pyramid with a configurable apex angle such that the pupil images overlap; "
              "its sensitivity and linearity against the 4-face pyramid for one band and for four bands. "
              "No goal: a measurement (a negative result is a result).")
def report_rows(h: dict) -> list[tuple[str, object, str]]:
    """Per band set and flattening: sensitivity (low / high order, vs the 4-face pyramid) and linear range."""
    rows: list[tuple[str, object, str]] = []
    for key, v in h.items():
        bands, _, flat = key.partition("_flattening")
        label = f"{'Z+Y+J+H' if bands == 'ZYJH' else bands}, flattening {flat}{' (images overlap)' if v['images_overlap'] else ''}"
        rows.append((f"{label}: sensitivity low / high order", f"{v['low_order_relative_sensitivity']:.3f} / "
                                                             f"{v['high_order_relative_sensitivity']:.3f}", "× 4-face"))
        lr = v["linear_range_nm"]
        rows.append((f"{label}: linear range of KL {' / '.join(lr)}", " / ".join(f"{x:.0f}" for x in lr.values()), "nm rms"))
    return rows
