"""``polypwfs bands`` and ``polypwfs photometry``: colour bands from an MKID resolution, photon budgets.

Orchestration only: the physics is in :mod:`polypwfs.spectral.bands` and
:mod:`polypwfs.spectral.photometry`. Bad input prints one line naming the field, the value and
the allowed range, and exits with code 2.
"""

from __future__ import annotations

import json
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from ..spectral.bands import DEFAULT_LAMBDA0_M, bands_from_resolution, resolve_bands
from ..spectral.photometry import photons_per_pixel, photons_per_subaperture
from ..units import to_si
from . import flag_errors

__all__ = ["register", "bands_command", "photometry_command"]

_BANDS_FLAGS = {"R0": "--resolution", "alpha": "--alpha", "start_m": "--from", "end_m": "--to", "lambda0_m": "--lambda0"}
"""Names :func:`bands_from_resolution` uses in its errors -> the flags of ``polypwfs bands``."""

_PHOTOMETRY_FLAGS = {
    "source.spectral_type": "--type",
    "source.magnitude": "--mag",
    "source.magnitude_band": "--mag-band",
    "pyramid.bands": "--bands",
    "bands": "--bands",
    "band": "--bands",
    "merge_bands": "--bands",
    "pyramid.colour_case": "--colour-case",
    "source.throughput": "--throughput",
    "subaperture_m": "--subaperture",
    "pixels_per_subaperture": "--pixels",
    "detector.quantum_efficiency": "--qe",
}
"""Names the band and photometry functions use in their errors -> the flags of ``polypwfs photometry``."""


def bands_command(
    resolution: float = typer.Option(..., "--resolution", help="energy resolution R0 = E/FWHM at --lambda0"),
    start: str = typer.Option("800nm", "--from", help="shortest wavelength, e.g. 800nm"),
    end: str = typer.Option("1800nm", "--to", help="longest wavelength, e.g. 1800nm"),
    alpha: float = typer.Option(1.0, "--alpha", help="R(l) = R0 (l0/l)^alpha: 1 = constant dE, 0.5 = Fano"),
    lambda0: str = typer.Option(
        f"{DEFAULT_LAMBDA0_M * 1e9:g}nm", "--lambda0", help="reference wavelength of R0"
    ),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
) -> None:
    """Colour bands resolvable by an MKID array between two wavelengths (one FWHM per band)."""
    with flag_errors(_BANDS_FLAGS):
        start_m = to_si(start, "m", field="--from")
        end_m = to_si(end, "m", field="--to")
        lambda0_m = to_si(lambda0, "m", field="--lambda0")
        bands = bands_from_resolution(resolution, start_m, end_m, alpha=alpha, lambda0_m=lambda0_m)
    if as_json:
        typer.echo(json.dumps([
            {"name": b.name, "centre_m": b.centre_m, "start_m": b.start_m, "end_m": b.end_m} for b in bands
        ], indent=2))
        return
    table = Table(caption=f"MKID colour bands: R0 = {resolution:g} at {lambda0_m * 1e9:g} nm, alpha = {alpha:g}")
    for col in ("band", "centre (nm)", "start (nm)", "end (nm)", "width (nm)"):
        table.add_column(col, justify="right")
    for b in bands:
        table.add_row(
            b.name, f"{b.centre_m * 1e9:.1f}", f"{b.start_m * 1e9:.1f}", f"{b.end_m * 1e9:.1f}",
            f"{b.width_m * 1e9:.1f}",
        )
    Console(width=100).print(table)


_DEFAULT_BANDS = "Z,Y,J,H"


def photometry_command(
    spectral_type: str = typer.Option(..., "--type", help="dwarf spectral type, A0V ... M5V"),
    magnitude: float = typer.Option(..., "--mag", help="Vega magnitude of the star"),
    magnitude_band: str = typer.Option("V", "--mag-band", help="band of --mag: V, R, I, Z, Y, J, H or K"),
    bands: str = typer.Option(_DEFAULT_BANDS, "--bands", help="comma-separated bands; 'Z+Y' is a group"),
    colour_case: Optional[int] = typer.Option(None, "--colour-case", help="use the paper's case 1-5 instead of --bands"),
    throughput: float = typer.Option(0.4, "--throughput", help="throughput up to the detector (0, 1]"),
    subaperture: str = typer.Option("0.2m", "--subaperture", help="side of a square subaperture"),
    pixels: int = typer.Option(4, "--pixels", help="detector pixels per subaperture"),
    quantum_efficiency: float = typer.Option(1.0, "--qe", help="detector quantum efficiency (0, 1]"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
) -> None:
    """Photons per second per band on one subaperture (and per pixel) for a dwarf star."""
    with flag_errors(_PHOTOMETRY_FLAGS):
        if colour_case is not None and bands != _DEFAULT_BANDS:
            raise ValueError(f"--bands: {bands!r} contradicts --colour-case {colour_case}, which selects its own bands; give one of them")
        band_list = resolve_bands(
            [b.strip() for b in bands.split(",") if b.strip()], colour_case=colour_case
        )
        d = to_si(subaperture, "m", field="--subaperture")
        per_subap = photons_per_subaperture(
            spectral_type, magnitude, magnitude_band, band_list,
            subaperture_m=d, throughput=throughput, quantum_efficiency=quantum_efficiency,
        )
        per_pixel = photons_per_pixel(
            spectral_type, magnitude, magnitude_band, band_list, subaperture_m=d,
            pixels_per_subaperture=pixels, throughput=throughput, quantum_efficiency=quantum_efficiency,
        )
    if as_json:
        typer.echo(json.dumps({"bands": {b.name: float(n) for b, n in zip(band_list, per_subap)}}, indent=2))
        return
    table = Table(
        caption=(
            f"{spectral_type.upper()}, {magnitude_band.upper()} = {magnitude:g}: {d * 100:g} cm subaperture, "
            f"throughput {throughput:g}, QE {quantum_efficiency:g}, {pixels} pixels/subaperture"
        )
    )
    for col in ("band", "range (nm)", "photons/s/subap", "photons/ms/subap", "photons/s/pixel"):
        table.add_column(col, justify="right")
    for b, n, p in zip(band_list, per_subap, per_pixel):
        table.add_row(
            b.name, f"{b.start_m * 1e9:.0f}-{b.end_m * 1e9:.0f}", f"{n:.4g}", f"{n / 1e3:.4g}", f"{p:.4g}"
        )
    table.add_row("total", "", f"{per_subap.sum():.4g}", f"{per_subap.sum() / 1e3:.4g}", f"{per_pixel.sum():.4g}")
    Console(width=120).print(table)


def register(app: typer.Typer) -> None:
    """Add the ``bands`` and ``photometry`` commands to ``app``."""
    app.command("bands")(bands_command)
    app.command("photometry")(photometry_command)
