"""Atmospheric dispersion on Maunakea between R (640 nm) and H (1650 nm), Smith (1993) index (H3).

Sec. "Atmospheric Dispersion Correction": with Smith's refractivity, P_dry = 60.5 kPa and
T = 275.5 K, "0.40" of dispersion between R (640 nm) and H-band (1650 nm) at 45 deg zenith
angle". Per case (axes ``task.model`` and ``task.zenith_deg``) :func:`dispersion_task` evaluates
the package's refraction (:func:`polypwfs.optics.adc.atmospheric_dispersion`, plane-parallel)

    Delta R(lambda) = [n(lambda) - n(640 nm)] tan z                                [rad]

on 640-1800 nm for Smith as printed in the paper and, as independent refractivity formulas,
Owens (1967), Edlen (1966) and Ciddor (1996, dry). The paper's own formula and inputs give
0.419" at 45 deg, not 0.40" (``physics_checks.md``: Owens 0.4191", Ciddor 0.4197", Edlen
0.4192"); the verdict says so.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..atmosphere.dispersion import refractivity
from ..optics.adc import MAS, Air, atmospheric_dispersion
from .claims import Verdict, claim

__all__ = ["dispersion_task", "analyse", "plot", "judge_h3", "MODELS", "REFERENCE_WAVELENGTH", "RED_WAVELENGTH"]

MODELS = ("smith", "owens", "edlen", "ciddor")
"""Smith (the paper's) and three standard dry-air refractivity formulas."""

REFERENCE_WAVELENGTH = 640e-9
"""R band, the blue end of the paper's number [m]."""

RED_WAVELENGTH = 1650e-9
"""H band, the red end of the paper's number [m]."""

WAVELENGTHS = np.linspace(640e-9, 1800e-9, 117)
"""Wavelengths of the dispersion curve [m] (10 nm steps; the PWFS range 800-1800 nm and R)."""

ARCSEC = 1e3 * MAS


def dispersion_task(cfg, params: dict) -> dict:
    """Dispersion relative to 640 nm for one refractivity model and zenith angle.

    ``params``: ``model`` (smith, owens, edlen, ciddor) and ``zenith_deg`` (0 <= z < 90). The site
    is the paper's Maunakea (60.5 kPa dry, 275.5 K, dry air); ``cfg`` is not used.

    Returns
    -------
    dict
        ``dispersion_mas`` (wavelength,) = R(lambda) - R(640 nm) [mas], positive: the red image lies
        below the 640 nm one (towards the horizon); ``dispersion_640_1650nm_arcsec`` [arcsec];
        ``refractivity_ppm`` (wavelength,) = (n - 1) 10^6.
    """
    unknown = sorted(set(params) - {"model", "zenith_deg"})
    if unknown:
        raise ValueError(f"task.{unknown[0]}: unknown parameter of dispersion (allowed: task.model, task.zenith_deg)")
    model = params.get("model", "smith")
    if model not in MODELS:
        raise ValueError(f"task.model: must be one of {', '.join(MODELS)} (got {model!r})")
    z = params.get("zenith_deg")
    if isinstance(z, bool) or not isinstance(z, (int, float)) or not 0 <= z < 90:
        raise ValueError(f"task.zenith_deg: must be a number in [0, 90) deg (got {z!r})")
    air = Air(model=model)
    zr = np.radians(float(z))
    # R(640 nm) - R(lambda): the image at lambda relative to 640 nm, towards the horizon for red light
    disp = 0.0 - atmospheric_dispersion(WAVELENGTHS, REFERENCE_WAVELENGTH, zr, air) / MAS
    pair = 0.0 - float(atmospheric_dispersion(RED_WAVELENGTH, REFERENCE_WAVELENGTH, zr, air)) / ARCSEC
    coords = {"wavelength": WAVELENGTHS}
    return {
        "dispersion_mas": xr.DataArray(disp, dims=["wavelength"], coords=coords,
                                       attrs={"units": "mas", "long_name": "R(640 nm) - R(lambda)"}),
        "dispersion_640_1650nm_arcsec": pair,
        "refractivity_ppm": xr.DataArray(refractivity(WAVELENGTHS, **air.kwargs()) * 1e6, dims=["wavelength"],
                                         coords=coords, attrs={"units": "1e-6"}),
    }


def analyse(results: xr.Dataset) -> dict:
    """The headline: 640-1650 nm dispersion at 45 deg for every model (arcsec), Smith's refractivities,
    and the tan z scaling of the 640-1650 nm dispersion."""
    r = results.sel(repeat=0)
    zeniths = [float(z) for z in r["task_zenith_deg"].values]
    models = [str(m) for m in r["task_model"].values]
    pair = r["dispersion_640_1650nm_arcsec"]
    smith = pair.sel(task_model="smith") if "smith" in models else pair.isel(task_model=0)
    out = {
        "dispersion_640_1650nm_45deg_arcsec": float(smith.sel(task_zenith_deg=45.0)) if 45.0 in zeniths else None,
        "dispersion_640_1650nm_45deg_arcsec_by_model": (
            {m: float(pair.sel(task_model=m, task_zenith_deg=45.0)) for m in models} if 45.0 in zeniths else {}
        ),
        "dispersion_640_1650nm_arcsec_by_zenith_deg": {f"{z:g}": float(smith.sel(task_zenith_deg=z)) for z in zeniths},
        "zenith_deg": zeniths,
        "site": {"dry_pressure_kpa": Air().pressure * 1e-3, "temperature_k": Air().temperature},
    }
    if "smith" in models:
        n = r["refractivity_ppm"].sel(task_model="smith").isel(task_zenith_deg=0)
        lam = n["wavelength"].values
        out["smith_refractivity_ppm_640nm"] = float(np.interp(REFERENCE_WAVELENGTH, lam, n.values))
        out["smith_refractivity_ppm_1650nm"] = float(np.interp(RED_WAVELENGTH, lam, n.values))
    tilted = [z for z in zeniths if z > 0]
    if tilted:
        # D(z) / tan z is a constant [n(640) - n(1650)] in the plane-parallel model
        per_tan = [float(smith.sel(task_zenith_deg=z)) / np.tan(np.radians(z)) for z in tilted]
        out["tan_z_scaling_max_relative_spread"] = float((max(per_tan) - min(per_tan)) / np.mean(per_tan))
    return out


def plot(results: xr.Dataset):
    """Dispersion relative to 640 nm versus wavelength for every zenith angle (Smith), with the paper's
    0.40" at 45 deg and 1650 nm and, right, the 640-1650 nm dispersion at 45 deg of every model against
    the paper's value and the independent check."""
    import matplotlib.pyplot as plt

    r = results.sel(repeat=0)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    smith = r.sel(task_model="smith") if "smith" in r["task_model"].values else r.isel(task_model=0)
    for z in r["task_zenith_deg"].values:
        d = smith["dispersion_mas"].sel(task_zenith_deg=z)
        ax.plot(d["wavelength"] * 1e9, d / 1e3, label=f"z = {float(z):g} deg")
    ax.plot([RED_WAVELENGTH * 1e9], [0.40], "k*", ms=11, label='paper: 0.40" (45 deg)')
    ax.axvspan(800, 1800, color="0.9", zorder=0, label="PWFS band")
    ax.set(xlabel="wavelength [nm]", ylabel="dispersion relative to 640 nm [arcsec]",
           title="Smith (1993), Maunakea: 60.5 kPa dry, 275.5 K")
    ax.legend(fontsize=8)
    models = [str(m) for m in r["task_model"].values]
    at45 = r["dispersion_640_1650nm_arcsec"].sel(task_zenith_deg=45.0)
    ax2.plot(range(len(models)), [float(at45.sel(task_model=m)) for m in models], "ko", label="this package")
    ax2.axhline(PAPER_DISPERSION_ARCSEC, color="C3", ls="--", label='paper: 0.40"')
    ax2.axhline(INDEPENDENT_DISPERSION_ARCSEC, color="C0", ls=":", label='independent check: 0.419"')
    ax2.set_xticks(range(len(models)), models)
    ax2.set(xlabel="refractivity model", ylabel="dispersion 640-1650 nm at 45 deg [arcsec]", ylim=(0.38, 0.43),
            title="640-1650 nm at 45 deg, by model")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- claim
PAPER_DISPERSION_ARCSEC = 0.40
"""H3 as printed."""

PAPER_PRECISION_ARCSEC = 0.005
"""Half a unit of the printed last digit: 0.40" stands for [0.395, 0.405)."""

INDEPENDENT_DISPERSION_ARCSEC = 0.419
"""The paper's formula and inputs evaluated independently (``physics_checks.md``: Smith 172.617 and
170.584 ppm at 640 and 1650 nm, tan 45 deg; Owens 0.4191", Ciddor 0.4197", Edlen 0.4192")."""

INDEPENDENT_TOLERANCE = 0.01
"""Our value must agree with the independent one within 1% (it is quoted to 3 digits)."""


@claim("H3", studies=("dispersion",),
       paper='Smith (1993) index, Maunakea P_dry = 60.5 kPa, T = 275.5 K: 0.40" of dispersion between 640 nm '
             "and 1650 nm at 45 deg zenith angle (ADC section)",
       thresholds='reproduced: our Smith value at 45 deg rounds to the printed 0.40" (within 0.005"); otherwise '
                  'not reproduced -- with the note that the paper\'s number is wrong when ours agrees within 1% '
                  'with the independent evaluation of the paper\'s own formula (0.419", physics_checks.md), '
                  "and that ours is in error when it does not")
def judge_h3(headlines: dict[str, dict]) -> Verdict:
    h = headlines["dispersion"]
    ours = h["dispersion_640_1650nm_45deg_arcsec"]
    if ours is None:
        return Verdict("not reproduced", notes=["no 45 deg case in the headline"])
    ours = float(ours)
    dev_check = ours / INDEPENDENT_DISPERSION_ARCSEC - 1
    numbers = {"dispersion_arcsec": ours, "paper_arcsec": PAPER_DISPERSION_ARCSEC,
               "independent_check_arcsec": INDEPENDENT_DISPERSION_ARCSEC,
               "deviation_from_paper_percent": 100 * (ours / PAPER_DISPERSION_ARCSEC - 1),
               "deviation_from_independent_check_percent": 100 * dev_check}
    for m, v in h.get("dispersion_640_1650nm_45deg_arcsec_by_model", {}).items():
        numbers[f"{m}_arcsec"] = float(v)
    if abs(ours - PAPER_DISPERSION_ARCSEC) < PAPER_PRECISION_ARCSEC:
        return Verdict("reproduced", numbers, [f'{ours:.3f}" rounds to the paper\'s 0.40"'])
    if abs(dev_check) <= INDEPENDENT_TOLERANCE:
        note = (f'the paper\'s number is wrong: its own formula and inputs give {ours:.3f}", {100 * (ours / 0.40 - 1):+.1f}% '
                f'from the printed 0.40"; ours agrees with the independent check (0.419") to {100 * abs(dev_check):.2f}%')
        return Verdict("not reproduced", numbers, [note])
    return Verdict("not reproduced", numbers,
                   [f'{ours:.3f}" agrees neither with the paper (0.40") nor with the independent check (0.419", '
                    f'{100 * dev_check:+.1f}%): an error in this package'])
