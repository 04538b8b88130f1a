"""Optical-gain commands: ``polypwfs og-lut`` (the look-up table of the paper's tracking step 1)
and ``polypwfs track`` (ratios, r0 and gains from recorded telemetry).

Orchestration only: the physics is in :mod:`polypwfs.optical_gain.convolutional` and
:mod:`polypwfs.optical_gain.lut`. Each command is a plain function added by :func:`register`;
bad input prints one line naming the field, the value and the allowed range, and exits with
code 2.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Literal, Optional, cast

import typer

from ..config import ConfigError, SystemConfig, load_config
from ..units import parse_range_spec
from . import check_output_file, fail

__all__ = ["register", "og_lut_command", "track_command", "MIN_TRACK_FRAMES"]


MIN_TRACK_FRAMES = 8
"""Fewest usable (finite) telemetry frames ``track`` accepts: the shortest ratio window, as for
``--window`` and the closed-loop tracker (``optical_gain.window`` >= 8 frames)."""

_LUT_FLAGS = {"r0": "--r0", "n_modes": "dm.n_modes"}
"""Names the LUT builder uses in its errors -> the flags or configuration fields the user wrote."""


def _load(config: str) -> SystemConfig:
    """A configuration from a YAML path or a preset name; one-line error otherwise."""
    try:
        return load_config(config)
    except ConfigError as exc:
        fail(exc)


def _r0_grid(text: Optional[str], config: SystemConfig) -> list[float]:
    """r0 values [m] from ``start:stop:num<unit>``, or the configuration's optical_gain grid.

    The number of points is checked against the memory of the table before the grid is made.
    """
    from ..memory import check_memory, lut_memory

    if text is None:
        og = config.optical_gain
        start, stop, num, flag = og.r0_min, og.r0_max, og.r0_points, "optical_gain.r0_points"
    else:
        start, stop, num = parse_range_spec(text, "m", field="--r0")
        flag = "--r0"
        if not (0 < start and (stop > start or num == 1)):
            raise ValueError(f"--r0: values must be > 0 and increasing, start < stop (got {text!r})")
    check_memory(lut_memory(config, num, r0_flag=flag), f"the look-up table ({num} r0 values)")
    if num == 1:
        return [start]
    return [start + (stop - start) * i / (num - 1) for i in range(num)]


def _check_lut(table, path: Path) -> None:
    """A dataset is an og-lut table: ``optical_gain`` (r0, band, mode) and an increasing r0."""
    var = table.get("optical_gain")
    if var is None or var.dims != ("r0", "band", "mode") or "r0" not in table.coords or "band" not in table.coords:
        fail(
            f"--lut {path}: not an optical-gain look-up table (needs optical_gain (r0, band, mode) "
            "with r0 and band coordinates, as written by polypwfs og-lut)"
        )
    import numpy as np

    r0 = table["r0"].values
    if r0.size < 2 or not np.all(np.diff(r0) > 0) or not np.all(np.isfinite(var.values)):
        fail(f"--lut {path}: the table needs at least 2 increasing r0 values and finite gains")


def og_lut_command(
    config: str = typer.Argument(..., help="configuration: a YAML file or a preset name (demo, keck2-paper)"),
    r0: Optional[str] = typer.Option(
        None, "--r0", help="r0 grid at 500 nm, start:stop:num<unit> (e.g. 5:30:26cm); default the config's optical_gain grid"
    ),
    out: Path = typer.Option(Path("og-lut.nc"), "--out", help="NetCDF file to write"),
    fits_path: Optional[Path] = typer.Option(None, "--fits", help="also write the table as FITS"),
    cache: Optional[Path] = typer.Option(None, "--cache", help="cache folder: reuse a table with the same key"),
    correction: str = typer.Option(
        "modes", "--correction", help="fitting-error band: 'modes' (the controlled KL modes) or 'dm' (DM pitch)"
    ),
) -> None:
    """Optical-gain look-up table g(r0, band, mode): convolutional model, fitting-error PSF."""
    from ..io import save_dataset
    from ..optical_gain.lut import build_lut, load_or_build_lut, lut_to_fits

    cfg = _load(config)
    try:
        if correction not in ("modes", "dm"):
            raise ValueError(f"--correction: must be 'modes' or 'dm' (got {correction!r})")
        if out.suffix not in (".nc", ".h5", ".nc4"):
            raise ValueError(f"--out: expected a .nc file (got {str(out)!r})")
        if fits_path is not None and fits_path.suffix.lower() not in (".fits", ".fit", ".fts"):
            raise ValueError(f"--fits: expected a .fits file (got {str(fits_path)!r})")
        grid = _r0_grid(r0, cfg)
    except ValueError as exc:
        fail(exc)
    check_output_file(out, "--out")
    if fits_path is not None:
        check_output_file(fits_path, "--fits")
    if cache is not None and cache.exists() and not cache.is_dir():
        fail(f"--cache: {str(cache)!r} exists and is not a folder")
    from .progress import console, make_progress

    t0 = time.perf_counter()
    console.print(
        f"og-lut: {len(grid)} r0 x {cfg.pyramid.colour_case and 'colour case ' + str(cfg.pyramid.colour_case) or ', '.join(cfg.pyramid.bands)}"
        f" x {cfg.dm.n_modes} modes at {cfg.telescope.resolution} px; keck2-paper (26 r0 x 6 bands x 500 modes) "
        "takes about 55 s on 2 cores",
        highlight=False,
    )
    # build_lut reports each stage when it ends: the description names the stage under way
    next_stage = {"model": "og-lut: optical gains", "gains": "og-lut"}
    with make_progress() as progress:
        task = progress.add_task("og-lut: KL basis and pyramid model", total=len(next_stage))

        def on_stage(stage: str, done: int, total: int) -> None:
            progress.update(task, advance=1, description=next_stage.get(stage, "og-lut"))

        try:
            if cache is not None:
                lut = load_or_build_lut(cfg, grid, cache, correction=cast(Literal["modes", "dm"], correction), progress=on_stage)
            else:
                lut = build_lut(cfg, grid, correction=cast(Literal["modes", "dm"], correction), progress=on_stage)
        except ValueError as exc:  # a configuration the model cannot sample
            head, sep, rest = str(exc).partition(": ")
            fail(f"{_LUT_FLAGS[head]}: {rest}" if sep and head in _LUT_FLAGS else exc)
        progress.update(task, completed=len(next_stage), description="og-lut")  # also a cache hit
    try:
        save_dataset(lut, out)
        if fits_path is not None:
            lut_to_fits(lut, fits_path)
    except OSError as exc:
        fail(f"--out: cannot write ({exc})")
    g = lut["optical_gain"]
    typer.echo(
        f"{out}: optical gains for {lut.sizes['r0']} r0 x {lut.sizes['band']} bands "
        f"({', '.join(str(b) for b in lut['band'].values)}) x {lut.sizes['mode']} modes, "
        f"g in [{float(g.min()):.3f}, {float(g.max()):.3f}], key {lut.attrs['lut_key']}, "
        f"{time.perf_counter() - t0:.1f} s"
    )


def track_command(
    telemetry: Path = typer.Argument(..., help="telemetry NetCDF (the telemetry.nc layout: c_band (time, band, mode))"),
    lut: Optional[Path] = typer.Option(None, "--lut", help="OG look-up table (og-lut output) to fit r0 and the optical gains"),
    method: str = typer.Option("lsq", "--method", help="ratio estimator: lsq (paper Eq. LSQ) or tls (Deming)"),
    window: Optional[str] = typer.Option(None, "--window", help="sliding window, e.g. 1s (default: the whole file)"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """Optical-gain ratios (and r0, g with a LUT) from recorded telemetry, frame by frame."""
    import json

    import numpy as np

    from ..optical_gain.lut import load_lut
    from ..optical_gain.tracking import OpticalGainTracker
    from ..simulation.telemetry import TelemetryError, load_telemetry
    from ..units import to_si

    if method not in ("lsq", "tls"):
        fail(f"--method: must be 'lsq' or 'tls' (got {method!r})")
    try:
        ds = load_telemetry(telemetry)
    except TelemetryError as exc:
        fail(exc)
    bands = [str(b) for b in ds["band"].values]
    c = ds["c_band"].values.astype(float)  # (time, band, mode)
    n_time, n_band, n_mode = c.shape
    if n_band < 2:
        fail(f"{telemetry}: c_band has {n_band} band; ratios need at least 2")
    n_finite = int(np.all(np.isfinite(c), axis=(1, 2)).sum())
    if n_finite < MIN_TRACK_FRAMES:
        fail(
            f"{telemetry}: {n_finite} of {n_time} frames have finite c_band; the ratios need at least "
            f"{MIN_TRACK_FRAMES} (frames with NaN are skipped)"
        )
    frame_rate = float(ds.attrs.get("frame_rate", 0.0)) or (
        1.0 / float(np.median(np.diff(ds["time"].values))) if n_time > 1 else 0.0
    )
    n_window = None
    if window is not None:
        try:
            seconds = to_si(window, "s", field="--window")
        except ValueError as exc:
            fail(exc)
        if not frame_rate > 0 or seconds <= 0:
            fail(f"--window: needs a positive window and a frame rate in the telemetry (got {window!r})")
        n_window = int(round(seconds * frame_rate))
        if not MIN_TRACK_FRAMES <= n_window <= n_time:
            fail(f"--window: {window!r} is {n_window} frames; allowed {MIN_TRACK_FRAMES} to {n_time} (the file's length)")
    noise = ds["noise_variance"].values if "noise_variance" in ds else None
    photons = ds["photons"].values if "photons" in ds else None
    if noise is not None and noise.shape != (n_band, n_mode):
        fail(f"{telemetry}: noise_variance has shape {noise.shape}, expected (band, mode) = {(n_band, n_mode)}")
    if method == "tls" and noise is None and photons is None:
        fail(
            f"{telemetry}: --method tls needs the noise variances: a noise_variance (band, mode) "
            "variable or per-band photon counts photons (time, band); neither is in the file"
        )
    noise_model = "noise_variance" if noise is not None else ("photons-only" if photons is not None else "none")
    if method == "tls" and noise_model == "photons-only":
        typer.echo(
            f"warning: {telemetry}: no noise_variance (band, mode); the TLS delta falls back to "
            "photons only (equal sensitivities in all bands), which biases the ratios",
            err=True,
        )
    table = None
    if lut is not None:
        if not lut.is_file():
            fail(f"--lut {lut}: {'is a folder' if lut.is_dir() else 'file not found'}; give an og-lut table (.nc)")
        try:
            table = load_lut(lut)
        except Exception as exc:  # noqa: BLE001 - any reader failure becomes one clear line
            fail(f"--lut {lut}: not a readable NetCDF look-up table ({exc.__class__.__name__}: {exc})")
        _check_lut(table, lut)
        _check_lut_matches(lut, table, ds, bands, n_mode)
    tracker = OpticalGainTracker(
        n_band, n_mode, method=cast(Literal["lsq", "tls"], method),  # checked above
        window=n_window, n_blocks=8 if n_window is None or n_window >= 16 else 2,
        noise_variance=noise,
    )
    c_poly = ds["c_poly"].values if "c_poly" in ds else None
    for t in range(n_time):
        tracker.update(c[t], None if c_poly is None else c_poly[t], None if photons is None else photons[t])
    ratios = tracker.ratios()
    out: dict[str, Any] = {
        "telemetry": str(telemetry),
        "method": method,
        "bands": bands,
        "reference_band": bands[tracker.reference_band],
        "frames_used": int(tracker.frames_used),
        "frames_skipped": int(tracker.frames_skipped),
        "window_frames": n_window,
        "noise_model": noise_model,
        "ratios": {b: [None if not np.isfinite(v) else float(v) for v in ratios[i]] for i, b in enumerate(bands)},
    }
    if table is not None:
        fit = tracker.fit_r0(table["optical_gain"].isel(mode=slice(0, n_mode)))
        out["r0_m"] = float(fit.r0)
        out["r0_at_lut_edge"] = bool(fit.at_edge)
        out["optical_gains"] = {b: [float(v) for v in fit.optical_gains[i]] for i, b in enumerate(bands)}
    if as_json:
        typer.echo(json.dumps(out))
        return
    typer.echo(f"{telemetry}: {out['frames_used']} frames used, {out['frames_skipped']} skipped, method {method}")
    for b in bands:
        vals = ", ".join("nan" if v is None else f"{v:.3f}" for v in out["ratios"][b][:12])
        typer.echo(f"  {b}/{out['reference_band']} by radial order: {vals}{' ...' if len(out['ratios'][b]) > 12 else ''}")
    if table is not None:
        typer.echo(f"  r0 = {out['r0_m'] * 100:.2f} cm at 500 nm{' (at the edge of the LUT)' if out['r0_at_lut_edge'] else ''}")


def _check_lut_matches(path: Path, table, ds, bands: list[str], n_mode: int) -> None:
    """Refuse (one line, exit 2) a look-up table made for another system than the telemetry's.

    Bands and mode count always; the configuration hash (telescope, pyramid, DM, L0:
    :func:`~polypwfs.optical_gain.lut.config_key`) when the telemetry carries its ``config``.
    """
    from ..config import validate_config
    from ..optical_gain.lut import config_key

    import yaml

    lut_bands = [str(b) for b in table["band"].values]
    if lut_bands != bands:
        fail(f"--lut {path}: bands {lut_bands} do not match the telemetry's {bands}")
    if table.sizes["mode"] < n_mode:
        fail(f"--lut {path}: {table.sizes['mode']} modes, the telemetry has {n_mode}")
    text = ds.attrs.get("config")
    if not text or "config_hash" not in table.attrs:
        return
    try:
        cfg = validate_config(yaml.safe_load(text), dump=True)
    except (ConfigError, yaml.YAMLError):
        return  # a configuration this version cannot read: bands and modes were checked
    want, have = config_key(cfg), str(table.attrs["config_hash"])
    if want != have:
        fail(
            f"--lut {path}: made for another system (config hash {have}, the telemetry's is {want}: "
            "telescope, pyramid, DM or L0 differ); rebuild it with polypwfs og-lut on the run's configuration"
        )
    if table.sizes["mode"] != n_mode:
        fail(f"--lut {path}: {table.sizes['mode']} modes, the telemetry has {n_mode}")


def register(app: typer.Typer) -> None:
    """Add the optical-gain commands (``og-lut``, ``track``) to ``app``."""
    app.command("og-lut")(og_lut_command)
    app.command("track")(track_command)
