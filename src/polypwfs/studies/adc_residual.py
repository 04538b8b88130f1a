"""Residual dispersion after the sensing path's ADC, 800-1800 nm, zenith 0-60 deg (issue #10, item 1).

Pure model evaluation (:mod:`polypwfs.optics.adc`): the default triplet ADC (N-BK7 / fused silica
/ CaF2, designed for 60 deg over 800-1800 nm, Smith refractivity, Maunakea) at the rotation
that corrects each zenith angle, then with errors: each prism's rotation off by 0.5, 1 and 2 deg,
the ADC set for a zenith angle 5 deg too small, and the sky following Ciddor with 20% humidity
while the ADC is set from Smith (dry). The science K-band path has its own ADC (designed for K,
2.0-2.4 um, same glasses): its residual over K is given alongside. Peak-to-valley of the
elevation residual over the band in mas and in lambda_Z/D = 17 mas (the paper's Keck unit).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ..optics.adc import ADC, LAMBDA_Z_OVER_D_MAS, MAS, Air
from . import register
from .claims import Verdict
from .goals import beyond, goal
from .products import write_products

__all__ = ["adc_residual", "residual_table", "headline", "CASES"]

CASES = ("correct", "rotation+0.5deg", "rotation+1deg", "rotation+2deg", "set_for_z-5deg", "sky_ciddor_rh20")
SENSING_BAND = (800e-9, 1800e-9)
K_BAND = (2.0e-6, 2.4e-6)
DESIGN_ZENITH_DEG = 60.0
"""Zenith angle [deg] the sensing ADC is designed for: its full dispersion corrects 60 deg."""


def residual_table(zenith_deg: np.ndarray, n_wavelengths: int = 101) -> xr.Dataset:
    """Residual dispersion (case, zenith, wavelength) and its peak-to-valley (module docstring)."""
    air = Air()
    sky_wet = Air(model="ciddor", relative_humidity=0.2)
    adc = ADC.design(band=SENSING_BAND, air=air, design_zenith=np.radians(DESIGN_ZENITH_DEG))
    k_adc = ADC.design(band=K_BAND, air=air, design_zenith=np.radians(DESIGN_ZENITH_DEG))
    lam = np.linspace(*SENSING_BAND, n_wavelengths)
    lam_k = np.linspace(*K_BAND, 41)
    res = np.zeros((len(CASES), zenith_deg.size, lam.size))
    rot = np.zeros((len(CASES), zenith_deg.size))
    k_pv = np.zeros(zenith_deg.size)
    for j, zd in enumerate(zenith_deg):
        z = np.radians(zd)
        phi = adc.rotation_for(z, air, SENSING_BAND)
        settings = {
            "correct": (phi, air),
            "rotation+0.5deg": (phi + np.radians(0.5), air),
            "rotation+1deg": (phi + np.radians(1.0), air),
            "rotation+2deg": (phi + np.radians(2.0), air),
            "set_for_z-5deg": (adc.rotation_for(np.radians(max(zd - 5.0, 0.0)), air, SENSING_BAND), air),
            "sky_ciddor_rh20": (phi, sky_wet),
        }
        for i, case in enumerate(CASES):
            rotation, sky = settings[case]
            rot[i, j] = rotation
            res[i, j] = adc.residual(lam, z, rotation, sky)[:, 0]
        k_pv[j] = np.ptp(k_adc.residual(lam_k, z, k_adc.rotation_for(z, air, K_BAND), air)[:, 0])
    pv = np.ptp(res, axis=-1) / MAS
    # first-order analytic residual of a rotation error e for a matched ADC:
    # r = (1 - cos(phi + e) / cos(phi)) Delta R(lambda); its peak-to-valley
    from ..optics.adc import atmospheric_dispersion

    dr_pv = np.array([np.ptp(atmospheric_dispersion(lam, adc.reference_wavelength, np.radians(z), air)) for z in zenith_deg]) / MAS
    return xr.Dataset(
        {
            "residual_mas": (("case", "zenith", "wavelength"), res / MAS, {"units": "mas", "long_name": "elevation residual"}),
            "pv_mas": (("case", "zenith"), pv, {"units": "mas"}),
            "pv_lambda_z_over_d": (("case", "zenith"), pv / LAMBDA_Z_OVER_D_MAS, {"units": "lambda_Z/D (17 mas)"}),
            "rotation_deg": (("case", "zenith"), np.degrees(rot)),
            "uncorrected_pv_mas": (("zenith",), dr_pv, {"units": "mas"}),
            "science_k_pv_mas": (("zenith",), k_pv * 1.0 / MAS, {"units": "mas", "long_name": "K-band ADC residual over 2.0-2.4 um"}),
        },
        coords={"case": list(CASES), "zenith": zenith_deg, "wavelength": lam},
        attrs={"glasses": ",".join(adc.glasses), "apex_angles_rad": ",".join(f"{a:.6g}" for a in adc.apex_angles),
               "reference_wavelength_m": adc.reference_wavelength, "design_zenith_deg": DESIGN_ZENITH_DEG, "model": "smith",
               "pressure_pa": air.pressure, "temperature_k": air.temperature},
    )


def headline(ds: xr.Dataset) -> dict:
    pv = ds.pv_mas

    def at(case: str, z: float) -> float:
        return float(pv.sel(case=case).sel(zenith=z, method="nearest"))

    return {
        "correct_pv_mas_at_45deg": at("correct", 45.0),
        "correct_pv_mas_max_0_60deg": float(pv.sel(case="correct").max()),
        "uncorrected_pv_mas_at_45deg": float(ds.uncorrected_pv_mas.sel(zenith=45.0, method="nearest")),
        "rotation_error_1deg_pv_mas_at_45deg": at("rotation+1deg", 45.0),
        "rotation_error_1deg_pv_lambda_z_over_d_at_45deg": at("rotation+1deg", 45.0) / LAMBDA_Z_OVER_D_MAS,
        "set_for_z-5deg_pv_mas_at_45deg": at("set_for_z-5deg", 45.0),
        "set_for_z-5deg_pv_lambda_z_over_d_at_60deg": at("set_for_z-5deg", 60.0) / LAMBDA_Z_OVER_D_MAS,
        "sky_ciddor_rh20_pv_mas_at_45deg": at("sky_ciddor_rh20", 45.0),
        "science_k_adc_pv_mas_max_0_60deg": float(ds.science_k_pv_mas.max()),
        "lambda_z_over_d_mas": LAMBDA_Z_OVER_D_MAS,
    }


def _figure(ds: xr.Dataset):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for case in ds.case.values:
        ax[0].semilogy(ds.zenith, np.maximum(ds.pv_mas.sel(case=case), 1e-3), "o-", label=case)
    ax[0].axhline(LAMBDA_Z_OVER_D_MAS, color="k", ls=":", label="lambda_Z/D = 17 mas")
    ax[0].set(xlabel="zenith angle [deg]", ylabel="residual peak-to-valley 800-1800 nm [mas]", title="ADC residual")
    ax[0].legend(fontsize=7)
    z = float(ds.zenith.sel(zenith=45.0, method="nearest"))
    for case in ds.case.values:
        ax[1].plot(ds.wavelength * 1e9, ds.residual_mas.sel(case=case, zenith=z), label=case)
    ax[1].set(xlabel="wavelength [nm]", ylabel="residual [mas]", title=f"zenith {z:g} deg")
    fig.tight_layout()
    return fig


@register("adc_residual")
def adc_residual(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """Write results.nc, figure.png, headline.json (ci: 15-deg zenith steps, 51 wavelengths)."""
    zenith = np.arange(0.0, 60.1, 5.0 if size == "full" else 15.0)
    ds = residual_table(zenith, 101 if size == "full" else 51)
    if progress:
        progress("adc_residual", 1, 1)
    return write_products(out, ds, headline(ds), _figure(ds))


# --------------------------------------------------------------------------- in the reproduction report
@beyond("adc_residual", title="Residual dispersion after the sensing path's ADC",
        issue="Item 1: residual dispersion over 800–1800 nm vs zenith angle 0–60° for a correct ADC and for "
              "angle errors, in mas and in λ_Z/D (17 mas at Keck); the science (K-band) path has its own ADC.")
def report_rows(h: dict) -> list[tuple[str, object, str]]:
    """The headline as the report's table (peak-to-valley over 800–1800 nm)."""
    return [
        ("no ADC, 45°", h["uncorrected_pv_mas_at_45deg"], "mas"),
        ("ADC at the right rotation, 45°", h["correct_pv_mas_at_45deg"], "mas"),
        ("ADC at the right rotation, worst over 0–60°", h["correct_pv_mas_max_0_60deg"], "mas"),
        ("rotation error 1°, 45°", h["rotation_error_1deg_pv_mas_at_45deg"], "mas"),
        ("rotation error 1°, 45°", h["rotation_error_1deg_pv_lambda_z_over_d_at_45deg"], "λ_Z/D"),
        ("ADC set for z − 5°, 45°", h["set_for_z-5deg_pv_mas_at_45deg"], "mas"),
        ("ADC set for z − 5°, 60°", h["set_for_z-5deg_pv_lambda_z_over_d_at_60deg"], "λ_Z/D"),
        ("sky Ciddor RH 20% (ADC set from dry Smith), 45°", h["sky_ciddor_rh20_pv_mas_at_45deg"], "mas"),
        ("science K-band ADC over 2.0–2.4 µm, worst over 0–60°", h["science_k_adc_pv_mas_max_0_60deg"], "mas"),
    ]


@goal("adc_residual/right_angle", study="adc_residual", source="issue #10, Tests",
      text="An ADC at the right angle leaves less than 1 mas of residual over the band at 45°.",
      rule="met: peak-to-valley residual over 800–1800 nm at 45° with the correct rotation < 1 mas; otherwise not met")
def _right_angle(headlines: dict[str, dict]) -> Verdict:
    pv = headlines["adc_residual"]["correct_pv_mas_at_45deg"]
    return Verdict("met" if pv < 1.0 else "not met", numbers={"correct_pv_mas_at_45deg": pv})


def expected_rotation_error_pv(uncorrected_pv: float, zenith_deg: float = 45.0, error_deg: float = 1.0) -> float:
    """First-order residual p-v [same unit as ``uncorrected_pv``] of a rotation error ``e``:
    ``(1 - cos(phi + e) / cos(phi)) Delta R_pv`` with ``cos(phi) = tan z / tan z_design`` (the
    counter-rotated prisms' dispersion scales as ``cos(phi)``; ``z_design`` = 60°)."""
    phi = np.arccos(np.tan(np.radians(zenith_deg)) / np.tan(np.radians(DESIGN_ZENITH_DEG)))
    return float((1.0 - np.cos(phi + np.radians(error_deg)) / np.cos(phi)) * uncorrected_pv)


@goal("adc_residual/wrong_angle", study="adc_residual", source="issue #10, Tests",
      text="A wrong angle leaves the expected residual.",
      rule="met: a 1° rotation error at 45° leaves within 1 mas of the first-order residual "
           "(1 - cos(phi + 1°) / cos phi) x the uncorrected p-v, cos phi = tan 45° / tan 60° (the correct "
           "ADC's own < 1 mas, which the formula leaves out, is the tolerance); otherwise not met")
def _wrong_angle(headlines: dict[str, dict]) -> Verdict:
    h = headlines["adc_residual"]
    measured, expected = h["rotation_error_1deg_pv_mas_at_45deg"], expected_rotation_error_pv(h["uncorrected_pv_mas_at_45deg"])
    return Verdict("met" if abs(measured - expected) < 1.0 else "not met",
                   numbers={"rotation_error_1deg_pv_mas": measured, "expected_first_order_mas": expected})
