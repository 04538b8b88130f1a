"""Residual PSDs: Z and H vs Z+Y+J+H inside the correction band (paper Fig. contrast_8cm, H12).

Reads the runs of ``limiting_magnitude`` (``save: [psd]``): the radially averaged PSD of the
closed-loop residual OPD (``ClosedLoop``: the mean of the 2-D periodograms of the
piston-removed pupil OPD after settling, zero-padded x2, so the frequency step is 1/(2D)), for
r0 = 8 cm, OG compensated, at H = 10.5 and 12.5. Per magnitude and single-band sensor X (H, Z):

* ``max_ratio_X``: max over the correction band of ``PSD_X(f) / PSD_poly(f)``, the paper's "up
  to a factor" (1.8 and 3.8 at H = 10.5, 2.2 and 4.5 at 12.5);
* ``band_ratio_X``: ``int PSD_X f df / int PSD_poly f df`` over the same band, the ratio of the
  residual variances there (the robust number: a maximum of a ratio of two noisy curves exceeds
  1 for noise alone).

The correction band is ``1/D <= f <= 1.5 m^-1`` (paper: "< 1.5 m^-1", inside the DM cut-off
1/(2 x 0.2 m) = 2.5 m^-1); the lowest ring, 1/(2D), is left out: below one cycle across the
pupil the periodogram is the pupil's window, not a resolved frequency.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from .claims import Verdict, claim
from .limiting_magnitude import POLY, sensor_label

__all__ = ["analyse", "plot", "judge_h12", "SOURCE", "MAGNITUDES", "F_MAX", "PAPER_MAX_RATIO"]

SOURCE = "limiting_magnitude"

MAGNITUDES = (10.5, 12.5)
"""H magnitudes of the paper's PSD figure."""

F_MAX = 1.5
"""Upper edge of the correction band [cycles/m] (paper Sec. 5.6)."""

R0 = 0.08
"""r0 of the paper's PSD figure [m]."""

PAPER_MAX_RATIO = {10.5: {"H": 1.8, "Z": 3.8}, 12.5: {"H": 2.2, "Z": 4.5}}
"""The paper's "up to" factors (Sec. 5.6, Fig. contrast_8cm; reference/headline_results.md H12)."""


def mag_key(m: float) -> str:
    """``10.5`` -> ``"H10.5"``."""
    return f"H{m:g}"


def _psds(results: xr.Dataset, magnitude: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Frequency [cycles/m] and each sensor's PSD [m^2 m^2] at r0 = 8 cm, compensated."""
    if "psd" not in results:
        raise ValueError("residual_psd: the limiting_magnitude runs have no 'psd' (the spec needs save: [psd])")
    res = results.isel(repeat=0) if "repeat" in results.dims else results
    if "optical_gain_compensation" in res.dims:
        if True not in set(res["optical_gain_compensation"].values.tolist()):
            raise ValueError("residual_psd: no OG-compensated runs in limiting_magnitude")
        res = res.sel(optical_gain_compensation=True)
    r0s = res["atmosphere_r0"].values
    mags = res["source_magnitude"].values
    if not np.any(np.isclose(r0s, R0)):
        raise ValueError(f"residual_psd: no r0 = {R0 * 100:g} cm runs (have {', '.join(f'{r * 100:g}' for r in r0s)} cm)")
    if not np.any(np.isclose(mags, magnitude)):
        raise ValueError(f"residual_psd: no H = {magnitude:g} runs (have {', '.join(f'{m:g}' for m in mags)})")
    p = res.isel(atmosphere_r0=int(np.flatnonzero(np.isclose(r0s, R0))[0]),
                 source_magnitude=int(np.flatnonzero(np.isclose(mags, magnitude))[0]))
    freq = np.asarray(res["psd_frequency"].values, float)
    out = {}
    for z in range(p.sizes["zip"]):
        c = p.isel(zip=z)
        if int(c["status"]) == 0:
            out[sensor_label(c["pyramid_bands"].values)] = np.asarray(c["psd"].values, float)
    return freq, out


def correction_band(freq: np.ndarray) -> np.ndarray:
    """Mask of ``1/D <= f <= F_MAX`` on the padding-2 ring axis (``1/D`` = the second ring)."""
    df = freq[1] - freq[0]
    return (freq >= 2 * df - 1e-12) & (freq <= F_MAX + 1e-12)


def analyse(results: xr.Dataset) -> dict:
    """Headline ``{"H10.5": {"max_ratio_H": ..., "band_ratio_H": ..., "f_at_max_H_per_m": ...,
    ...}, "H12.5": {...}}``."""
    table: dict = {"f_max_per_m": F_MAX, "r0_m": R0}
    for m in MAGNITUDES:
        freq, psd = _psds(results, m)
        band = correction_band(freq)
        entry: dict = {"f_min_per_m": float(freq[band][0]) if band.any() else None}
        if POLY not in psd:
            table[mag_key(m)] = dict(entry, error="no polychromatic run")
            continue
        poly = psd[POLY][band]
        f = freq[band]
        for name in ("H", "Z"):
            if name not in psd:
                continue
            ratio = psd[name][band] / poly
            i = int(np.nanargmax(ratio))
            entry[f"max_ratio_{name}"] = round(float(ratio[i]), 4)
            entry[f"f_at_max_{name}_per_m"] = round(float(f[i]), 4)
            entry[f"band_ratio_{name}"] = round(float(np.sum(psd[name][band] * f) / np.sum(poly * f)), 4)
        table[mag_key(m)] = entry
    return table


def plot(results: xr.Dataset):
    """Radially averaged residual PSD vs spatial frequency, one panel per magnitude (as the paper's
    Fig. contrast_8cm), the three OG-compensated sensors; dotted: the correction band's edge."""
    import matplotlib.pyplot as plt

    from .limiting_magnitude import _COLOURS

    fig, axes = plt.subplots(len(MAGNITUDES), 1, figsize=(6.4, 3.4 * len(MAGNITUDES)), squeeze=False, sharex=True)
    for ax, m in zip(axes[:, 0], MAGNITUDES):
        freq, psd = _psds(results, m)
        for name, p in psd.items():
            keep = freq > 0
            ax.loglog(freq[keep], p[keep] * 1e18, color=_COLOURS.get(name), label=f"{name} PWFS")
        ax.axvline(F_MAX, color="0.5", ls=":", lw=1, label=f"{F_MAX:g} m$^{{-1}}$")
        ax.set_title(f"H = {m:g}, G2V, $r_0$ = {R0 * 100:g} cm, OG compensated")
        ax.set_ylabel("residual PSD [nm$^2$ m$^2$]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("spatial frequency [m$^{-1}$]")
    fig.tight_layout()
    return fig


# H12 thresholds: a factor 1.5 either way on the paper's "up to" factors (a maximum over a
# noisy curve: the paper's figure is one run too).
H12_FACTOR = 1.5


@claim("H12", studies=("residual_psd",),
       paper="Fig. contrast_8cm (G star, r0 = 8 cm, OG compensated): inside the correction band (< 1.5 m^-1) the "
             "polychromatic residual PSD is lower than the H-band one by up to x1.8 and than the Z-band one by up "
             "to x3.8 at H = 10.5; x2.2 and x4.5 at H = 12.5",
       thresholds=f"reproduced: at both magnitudes the band-integrated PSD ratios H/poly and Z/poly are > 1 and the "
                  f"four maximum ratios are within a factor {H12_FACTOR} of the paper's; partly: the four "
                  "band-integrated ratios are > 1 (polychromatic lowest) but a maximum ratio is outside the "
                  "factor; otherwise not reproduced")
def judge_h12(headlines: dict[str, dict]) -> Verdict:
    """H12 from ``residual_psd``'s headline."""
    h = headlines["residual_psd"]
    numbers, notes = {}, []
    lower, in_factor = True, True
    for m in MAGNITUDES:
        e = h.get(mag_key(m), {})
        for name in ("H", "Z"):
            mx, band = e.get(f"max_ratio_{name}"), e.get(f"band_ratio_{name}")
            paper = PAPER_MAX_RATIO[m][name]
            numbers[f"max_ratio_{name}_{mag_key(m)}"] = mx
            numbers[f"band_ratio_{name}_{mag_key(m)}"] = band
            numbers[f"paper_max_ratio_{name}_{mag_key(m)}"] = paper
            if mx is None or band is None:
                notes.append(f"{mag_key(m)}: no {name} ratio")
                lower = in_factor = False
                continue
            lower &= band > 1
            ok = paper / H12_FACTOR <= mx <= paper * H12_FACTOR
            in_factor &= ok
            notes.append(f"{mag_key(m)} {name}/poly: max {mx:.2f} (paper {paper}), band-integrated {band:.2f}")
    if lower and in_factor:
        return Verdict("reproduced", numbers, notes)
    if lower:
        return Verdict("partly", numbers, notes)
    return Verdict("not reproduced", numbers, notes)
