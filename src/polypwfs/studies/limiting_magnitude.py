"""Limiting magnitude: K-band Strehl vs H magnitude for Z, H and Z+Y+J+H sensors (paper Fig. SRvH, H11).

Paper Sec. 5.6: a G2V star, r0 = 8 and 16 cm, photon noise, 500 Hz, modulation 3 lambda/D at Z
for every sensor, 500 KL modes; each sensor with and without optical-gain compensation (the
polychromatic one through its own tracker, the single-band ones through the closed-loop PSF),
the four control updates (1/g, noise propagation, band weights, Gendron & Lena modal gains) on
every OG update. The sweep is ``specs/limiting_magnitude.yaml``; ``residual_psd`` analyses the
PSDs of the same runs.

**Limiting magnitude** (decided here; the paper does not define it): in each panel (one r0, with
or without compensation) the level is half the best bright-star K-band Strehl of the three
sensors, ``S_lim = 0.5 max_sensor S(m_brightest)``, and a sensor's limiting magnitude is the H
magnitude at which its Strehl, linearly interpolated in magnitude, first falls below that level.
One level per panel makes the shift between two sensors the horizontal distance between their
curves at the same science image quality, which is what "extends the limiting magnitude by N
magnitudes" reads off the paper's figure; half the bright-star Strehl is where photon noise
has become the dominant error (it costs as much as every other term together). A curve still
above the level at the faintest magnitude gives a lower bound (``censored: "above"``), one
already below it at the brightest an upper bound (``"below"``); the shifts carry the bound
(``"exact"``, ``"lower"``, ``"upper"``, ``"unknown"``).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from .claims import Verdict, claim

__all__ = ["analyse", "plot", "limiting_magnitude", "sensor_label", "judge_h11", "STREHL_FRACTION", "POLY", "PANEL_CLAIM"]

STREHL_FRACTION = 0.5
"""Limiting level as a fraction of the panel's best bright-star K-band Strehl."""

LOST_LOCK_NM = 1100.0
"""Residual rms [nm] above which a run has lost lock: half the K-band wavelength (2.2 um)."""

POLY = "Z+Y+J+H"
"""Label of the polychromatic sensor (colour case 2)."""

PANEL_CLAIM = "r0_8cm_comp"
"""The panel of the paper's claim: r0 = 8 cm, OG compensated."""


def sensor_label(bands: str) -> str:
    """``"Z,Y,J,H"`` (a ``pyramid_bands`` coordinate) -> ``"Z+Y+J+H"``."""
    return "+".join(str(bands).split(","))


def panel_key(r0_m: float, compensation: bool) -> str:
    """``"r0_8cm_comp"``, ``"r0_16cm_nocomp"``..."""
    return f"r0_{r0_m * 100:g}cm_{'comp' if compensation else 'nocomp'}"


def limiting_magnitude(magnitude: np.ndarray, strehl: np.ndarray, level: float) -> tuple[float, str]:
    """The magnitude where ``strehl`` first falls below ``level`` (linear interpolation).

    Parameters
    ----------
    magnitude : ndarray, shape (n,)
        H magnitudes, increasing (fainter).
    strehl : ndarray, shape (n,)
        K-band Strehl at each magnitude; NaN points (failed runs) are skipped.
    level : float
        Limiting Strehl.

    Returns
    -------
    (m_lim, censored) : (float, str)
        ``censored`` is ``"none"``, ``"above"`` (never below the level: ``m_lim`` is the faintest
        magnitude, a lower bound) or ``"below"`` (below it at the brightest magnitude: an upper
        bound); ``(nan, "none")`` without finite points.
    """
    m, s = np.asarray(magnitude, float), np.asarray(strehl, float)
    ok = np.isfinite(m) & np.isfinite(s)
    m, s = m[ok], s[ok]
    if m.size == 0:
        return float("nan"), "none"
    order = np.argsort(m)
    m, s = m[order], s[order]
    below = np.flatnonzero(s < level)
    if below.size == 0:
        return float(m[-1]), "above"
    i = int(below[0])
    if i == 0:
        return float(m[0]), "below"
    # s[i-1] >= level > s[i]: the crossing between m[i-1] and m[i]
    frac = (s[i - 1] - level) / (s[i - 1] - s[i])
    return float(m[i - 1] + frac * (m[i] - m[i - 1])), "none"


_BOUND = {("none", "none"): "exact", ("above", "none"): "lower", ("none", "below"): "lower",
          ("above", "below"): "lower", ("none", "above"): "upper", ("below", "none"): "upper",
          ("below", "above"): "upper"}


def _shift(lm: dict, cens: dict, a: str, b: str) -> tuple[float | None, str]:
    """``lm[a] - lm[b]`` and what it is: exact, a lower or an upper bound, or unknown."""
    if a not in lm or b not in lm or not (np.isfinite(lm[a]) and np.isfinite(lm[b])):
        return None, "unknown"
    return round(lm[a] - lm[b], 3), _BOUND.get((cens[a], cens[b]), "unknown")


def _curves(results: xr.Dataset, variable: str = "strehl_k"):
    """Yield (r0 [m], compensation, {sensor label: (magnitudes, variable)})."""
    res = results.isel(repeat=0) if "repeat" in results.dims else results
    comps = res["optical_gain_compensation"].values if "optical_gain_compensation" in res.dims else [None]
    for comp in comps:
        rc = res.sel(optical_gain_compensation=comp) if comp is not None else res
        flag = bool(comp) if comp is not None else bool(rc["optical_gain_compensation"])
        for r0 in rc["atmosphere_r0"].values:
            p = rc.sel(atmosphere_r0=r0)
            curves = {}
            for z in range(p.sizes["zip"]):
                c = p.isel(zip=z)
                s = np.where(c["status"].values == 0, c[variable].values, np.nan)
                curves[sensor_label(c["pyramid_bands"].values)] = (np.asarray(c["source_magnitude"].values, float), s)
            yield float(r0), flag, curves


def analyse(results: xr.Dataset) -> dict:
    """Headline: per panel (``r0_8cm_comp``...), each sensor's K-band Strehl curve, the limiting
    level, the limiting magnitudes and the shifts of the polychromatic curve against H and Z;
    the claim's shifts (r0 = 8 cm, compensated) are repeated at the top level."""
    table: dict = {
        "definition": (f"limiting magnitude: H magnitude where the K-band Strehl (linearly interpolated) first falls "
                       f"below {STREHL_FRACTION:g} x the panel's best bright-star K-band Strehl"),
        "strehl_fraction": STREHL_FRACTION,
    }
    residuals = {(r0, comp): curves for r0, comp, curves in _curves(results, "residual_rms_nm")} if "residual_rms_nm" in results else {}
    for r0, comp, curves in _curves(results):
        bright = [s[np.argmin(np.where(np.isfinite(s), m, np.inf))] for m, s in curves.values() if np.isfinite(s).any()]
        level = STREHL_FRACTION * float(np.max(bright)) if bright else float("nan")
        lm, cens = {}, {}
        for name, (m, s) in curves.items():
            lm[name], cens[name] = limiting_magnitude(m, s, level)
        panel = {
            "r0_m": r0, "compensation": comp, "strehl_level": round(level, 4),
            "magnitude_h": sorted({float(x) for m, _ in curves.values() for x in m}),
            "strehl_k": {name: [None if not np.isfinite(x) else round(float(x), 4) for x in s[np.argsort(m)]]
                         for name, (m, s) in curves.items()},
            "limiting_magnitude_h": {k: round(v, 3) if np.isfinite(v) else None for k, v in lm.items()},
            "censored": cens,
            # runs whose loop lost lock: residual rms above half the K-band wavelength (a loop
            # worse than no correction at all in K; the compensator ran away, docs/studies.md)
            "lost_lock_magnitudes_h": {name: [float(x) for x, r in zip(m, res) if np.isfinite(r) and r > LOST_LOCK_NM]
                                       for name, (m, res) in residuals.get((r0, comp), {}).items()},
        }
        for ref in ("H", "Z"):
            panel[f"shift_vs_{ref}_mag"], panel[f"shift_vs_{ref}_bound"] = _shift(lm, cens, POLY, ref)
        panel["shift_h_vs_z_mag"], panel["shift_h_vs_z_bound"] = _shift(lm, cens, "H", "Z")
        table[panel_key(r0, comp)] = panel
    if PANEL_CLAIM in table:
        for ref in ("H", "Z"):
            table[f"shift_vs_{ref}_mag"] = table[PANEL_CLAIM][f"shift_vs_{ref}_mag"]
            table[f"shift_vs_{ref}_bound"] = table[PANEL_CLAIM][f"shift_vs_{ref}_bound"]
    return table


_COLOURS = {"Z": "tab:blue", "H": "tab:red", POLY: "tab:green"}


def plot(results: xr.Dataset):
    """K-band Strehl vs H magnitude, one panel per r0 (as the paper's Fig. SRvH): each sensor a
    colour, solid with OG compensation, dashed without; the dotted line is the limiting level."""
    import matplotlib.pyplot as plt

    panels: dict[float, list] = {}
    for r0, comp, curves in _curves(results):
        panels.setdefault(r0, []).append((comp, curves))
    table = analyse(results)
    fig, axes = plt.subplots(len(panels), 1, figsize=(6.4, 3.6 * len(panels)), squeeze=False, sharex=True)
    for ax, (r0, items) in zip(axes[:, 0], sorted(panels.items())):
        for comp, curves in sorted(items, key=lambda t: not t[0]):
            for name, (m, s) in curves.items():
                o = np.argsort(m)
                ax.plot(m[o], s[o], "-o" if comp else "--s", ms=3.5, color=_COLOURS.get(name),
                        label=f"{name}, {'OG compensated' if comp else 'no OG compensation'}")
            level = table[panel_key(r0, comp)]["strehl_level"]
            if comp and np.isfinite(level):
                ax.axhline(level, color="0.5", ls=":", lw=1, label=f"limiting level ({STREHL_FRACTION:g} x bright)")
        ax.set_title(f"$r_0$ = {r0 * 100:g} cm, G2V")
        ax.set_ylabel("K-band Strehl ratio")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    axes[-1, 0].set_xlabel("H-band magnitude")
    fig.tight_layout()
    return fig


# H11 thresholds: the paper says "at least 1 magnitude" vs H and "almost 2 magnitudes" vs Z; a
# quarter magnitude (half the 0.5-mag grid step) of tolerance on the first, half a magnitude on
# the second.
H11_MIN_SHIFT_VS_H = 0.75
H11_SHIFT_VS_Z = (1.5, 2.5)


@claim("H11", studies=("limiting_magnitude",),
       paper="Fig. SRvH: comparing the OG-compensated curves (G star, r0 = 8 cm), the polychromatic PWFS "
             "(case 2, Z+Y+J+H) extends the limiting magnitude by at least 1 magnitude vs an H-band PWFS and "
             "almost 2 magnitudes vs a Z-band PWFS",
       thresholds=f"limiting magnitude: K-band Strehl below {STREHL_FRACTION:g} x the panel's best bright-star Strehl; "
                  f"r0 = 8 cm, compensated. reproduced: shift vs H >= {H11_MIN_SHIFT_VS_H} mag and "
                  f"{H11_SHIFT_VS_Z[0]} <= shift vs Z <= {H11_SHIFT_VS_Z[1]} mag; partly: both shifts > 0 "
                  "(polychromatic extends the limiting magnitude against both); otherwise not reproduced")
def judge_h11(headlines: dict[str, dict]) -> Verdict:
    """H11 from ``limiting_magnitude``'s headline (panel r0 = 8 cm, compensated). A bound counts
    where it decides: a lower bound meeting a lower threshold, an upper bound failing one."""
    h = headlines["limiting_magnitude"]
    dh, bh = h.get("shift_vs_H_mag"), h.get("shift_vs_H_bound", "unknown")
    dz, bz = h.get("shift_vs_Z_mag"), h.get("shift_vs_Z_bound", "unknown")
    numbers = {"shift_vs_H_mag": dh, "shift_vs_Z_mag": dz, "paper_shift_vs_H_mag": ">= 1", "paper_shift_vs_Z_mag": "~2"}
    notes = [f"shift vs H: {dh} mag ({bh}); shift vs Z: {dz} mag ({bz})"]
    for name, mags in h.get(PANEL_CLAIM, {}).get("lost_lock_magnitudes_h", {}).items():
        if mags:
            notes.append(f"{name} lost lock (residual > {LOST_LOCK_NM:g} nm) at H = {', '.join(f'{x:g}' for x in mags)}")
    for key in ("r0_16cm_comp",):
        if key in h:
            p = h[key]
            notes.append(f"{key}: shift vs H {p.get('shift_vs_H_mag')} mag ({p.get('shift_vs_H_bound', 'unknown')}), "
                         f"vs Z {p.get('shift_vs_Z_mag')} mag ({p.get('shift_vs_Z_bound', 'unknown')})")
    if dh is None or dz is None or "unknown" in (bh, bz):
        return Verdict("not reproduced", numbers, notes + ["a shift is undetermined (missing or failed curve)"])

    def at_least(x, bound, t):  # True / False / None (undecided by a bound)
        if x >= t:
            return True if bound in ("exact", "lower") else None
        return False if bound in ("exact", "upper") else None

    def at_most(x, bound, t):
        if x <= t:
            return True if bound in ("exact", "upper") else None
        return False if bound in ("exact", "lower") else None

    pos_h, pos_z = at_least(dh, bh, 1e-9), at_least(dz, bz, 1e-9)
    ok_h = at_least(dh, bh, H11_MIN_SHIFT_VS_H)
    ok_z = at_least(dz, bz, H11_SHIFT_VS_Z[0])
    ok_z2 = at_most(dz, bz, H11_SHIFT_VS_Z[1])
    if ok_h and ok_z and ok_z2:
        return Verdict("reproduced", numbers, notes)
    if pos_h and pos_z:
        if ok_h and ok_z and ok_z2 is None:
            notes.append("shift vs Z is only a lower bound (a curve does not cross the level in the range)")
        return Verdict("partly", numbers, notes)
    if pos_h is None or pos_z is None:
        notes.append("a shift's sign is undecided (a curve does not cross the level in the range)")
    return Verdict("not reproduced", numbers, notes)
