"""``polypwfs mkid``: MKID photon files -> colour-band frames.

Orchestration only: reading, validation and binning are in :mod:`polypwfs.wfs.photons`. Bad
input (an unknown band, a bad photon file, a missing option) prints one line and exits with
code 2, without a traceback.
"""

from __future__ import annotations

import contextlib
import math
import tempfile
import warnings
from pathlib import Path
from typing import Iterator, Optional

import typer

from ..spectral.bands import resolve_bands
from ..wfs.photons import (
    PIPELINE_FLAG_NAMES,
    PROBLEM_FLAGS,
    BinningError,
    PhotonFileError,
    _format_bytes,
    available_memory,
    bin_photon_file,
    save_frames,
)

__all__ = ["register", "mkid_app", "bin_command", "simulate_command", "parse_bands"]

mkid_app = typer.Typer(
    name="mkid",
    help="MKID photon files (Mazin-lab pipeline HDF5 tables) and colour-band frames.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def check_output(path: Path, flag: str = "--out") -> None:
    """Refuse an output path that cannot be written, before any work (one line, exit code 2)."""
    if path.is_dir():
        _fail(f"{flag} {path}: is a directory; give a file name")
    if not path.parent.is_dir():
        _fail(f"{flag} {path}: directory {path.parent} does not exist")
    try:  # the only sure test of writability: make (and remove) a file there
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as exc:
        _fail(f"{flag} {path}: cannot write in {path.parent} ({exc.strerror or exc})")


@contextlib.contextmanager
def one_line_warnings() -> Iterator[None]:
    """Show warnings raised inside as one ``warning: ...`` line each (once per message), not as
    Python's two-line ``file:line: Category: message`` plus source line."""
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        text = " ".join(str(message).split())
        if text not in seen:
            seen.add(text)
            typer.echo(f"warning: {text}", err=True)

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = show
        yield


_FLAG_OF = {"frame_rate": "--frame-rate", "snr_photons": "--snr-photons", "exclude_flags": "--exclude-flags"}


def parse_exclude_flags(text: Optional[str]) -> Optional[tuple[str, ...]]:
    """``None`` -> the pipeline's problem flags; ``"none"`` -> (); ``"a,b"`` -> those flags."""
    if text is None:
        return None
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if names in ((), ("none",)):
        return ()
    unknown = [n for n in names if n not in PIPELINE_FLAG_NAMES]
    if unknown:
        _fail(f"--exclude-flags {text!r}: unknown flag {unknown[0]!r} (allowed: none, or any of "
              f"{', '.join(PIPELINE_FLAG_NAMES)})")
    return names


def parse_bands(text: str):
    """``"2"`` -> the paper's colour case 2; ``"Z,Y,J,H"`` or ``"Z+Y,J+H"`` -> those bands."""
    text = text.strip()
    if text.isdigit():
        return resolve_bands((), colour_case=int(text))
    names = [n.strip() for n in text.split(",") if n.strip()]
    return resolve_bands(names)


@mkid_app.command("bin")
def bin_command(
    photons: Path = typer.Argument(..., help="photon file (1.x or pre-2021 pipeline layout)"),
    bands: str = typer.Option("2", "--bands", help="colour case 1-5, or band names: Z,Y,J,H or Z+Y,J+H"),
    frame_rate: Optional[float] = typer.Option(None, "--frame-rate", help="fixed frame rate [Hz]"),
    snr_photons: Optional[int] = typer.Option(
        None, "--snr-photons", help="adaptive frames: close a frame at this many in-band photons in the pupil"
    ),
    out: Path = typer.Option(..., "--out", help="output NetCDF file (written atomically)"),
    exclude_flags: Optional[str] = typer.Option(
        None, "--exclude-flags",
        help="pixel flags whose photons are left out, comma-separated, or 'none' "
        f"(default: the pipeline's problem flags {','.join(PROBLEM_FLAGS)})",
    ),
    include_flagged: bool = typer.Option(False, "--include-flagged", help="same as --exclude-flags none"),
    weighted: bool = typer.Option(False, "--weighted", help="sum the weight column instead of counting"),
) -> None:
    """Bin an MKID photon file into frames per colour band (dims time, band, y, x)."""
    if (frame_rate is None) == (snr_photons is None):
        _fail("give exactly one of --frame-rate (Hz) or --snr-photons (photons per frame)")
    if frame_rate is not None and not (frame_rate > 0 and math.isfinite(frame_rate)):
        _fail(f"--frame-rate {frame_rate:g}: must be a positive number of Hz")
    if snr_photons is not None and snr_photons < 1:
        _fail(f"--snr-photons {snr_photons}: must be >= 1 photon per frame")
    if include_flagged and exclude_flags is not None:
        _fail("give --exclude-flags or --include-flagged, not both")
    names = () if include_flagged else parse_exclude_flags(exclude_flags)
    try:
        band_list = parse_bands(bands)
    except ValueError as exc:
        _fail(f"--bands {bands!r}: {exc}")
    check_output(out)
    values = {"frame_rate": f"{frame_rate:g}" if frame_rate is not None else "",
              "snr_photons": str(snr_photons), "exclude_flags": repr(exclude_flags)}
    try:
        ds = bin_photon_file(
            photons, band_list, frame_rate=frame_rate, snr_photons=snr_photons,
            exclude_flags=names, weighted=weighted,
        )
    except BinningError as exc:
        _fail(f"{_FLAG_OF.get(exc.field, exc.field)} {values.get(exc.field, '')}: {exc.problem}")
    except PhotonFileError as exc:
        _fail(str(exc))
    except (ValueError, OSError) as exc:
        _fail(f"{photons}: {' '.join(str(exc).split())}")
    try:
        save_frames(ds, out)
    except OSError as exc:
        _fail(f"--out {out}: cannot write ({exc.strerror or exc})")
    a = ds.attrs
    typer.echo(
        f"{out}: {ds.sizes['time']} frames x {ds.sizes['band']} bands ({', '.join(ds.band.values)}) "
        f"x {ds.sizes['y']} x {ds.sizes['x']} pixels; {a['n_binned']:.0f} of {a['n_photons']:.0f} photons "
        f"binned, {a['n_out_of_band']:.0f} outside every band, {a['n_flagged_pixels']:.0f} on excluded "
        f"pixels, {a['n_outside_frames']:.0f} outside complete frames"
    )


@mkid_app.command("simulate")
def simulate_command(
    config: str = typer.Argument(..., help="configuration: a YAML file or a preset name"),
    seconds: float = typer.Option(1.0, "--seconds", help="simulated time [s]"),
    out: Path = typer.Option(Path("photons.h5"), "--out", help="photon file to write (1.x pipeline layout)"),
) -> None:
    """Run the closed loop and record the MKID photons of every frame (event mode) to a file.

    The loop closes on frame-mode measurements; the file holds an event-mode realisation of the
    same detector-plane intensities (positions, arrival times in us, measured wavelengths).
    """
    from ..config import ConfigError, load_config

    try:
        cfg = load_config(config)
    except ConfigError as exc:
        _fail(str(exc))
    if cfg.source.magnitude is None:
        _fail("source.magnitude: a photon file needs a star of finite magnitude (got null = noise-free)")
    if not (seconds > 0 and math.isfinite(seconds)):
        _fail(f"--seconds {seconds:g}: must be a positive time [s]")
    if seconds * 1e6 >= 2**32:
        _fail(f"--seconds {seconds:g}: exceeds the photon file's uint32 microsecond clock "
              f"({2**32 / 1e6:.2f} s); simulate several files")
    fr = cfg.control.frame_rate
    n_frames = max(1, int(round(seconds * fr)))
    n_band = len(resolve_bands(cfg.pyramid.bands, colour_case=cfg.pyramid.colour_case))
    need = simulate_memory(n_frames, n_band, cfg.dm.n_modes)
    have = available_memory()
    if need > have:
        _fail(f"--seconds {seconds:g}: {n_frames:,} loop frames of {n_band} bands x {cfg.dm.n_modes} modes "
              f"need {_format_bytes(need)} of telemetry memory; this machine has {_format_bytes(have)} available")
    check_output(out)
    with one_line_warnings():  # the count-rate warning, from calibration or the run: one line
        band_names = _simulate(cfg, seconds, out, n_frames)
    typer.echo(f"{out}: {seconds:g} s of closed loop at {fr:g} Hz, bands {', '.join(band_names)}")


def _simulate(cfg, seconds: float, out: Path, n_frames: int) -> tuple[str, ...]:
    """Build the system, run the loop and stream its photons to ``out``; the band names."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    from ..simulation.loop import BLAS_THREADS, ClosedLoop, build
    from ..wfs.photons import simulate_photon_file

    system = build(cfg)
    loop = ClosedLoop(system, n_frames)

    def intensity(_t: float) -> np.ndarray:
        loop.step()
        return system.sensor.last_intensities

    rng = np.random.default_rng(system.seeds["detector"] + 1)
    try:
        with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
            simulate_photon_file(
                out, intensity, system.sensor.rates, seconds, cfg.control.frame_rate,
                system.sensor.detector, rng, header={"config": cfg.to_yaml(), "seed": cfg.seed},
            )
    except PhotonFileError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"--out {out}: cannot write ({exc.strerror or exc})")
    return tuple(system.band_names)


def simulate_memory(n_frames: int, n_band: int, n_modes: int) -> int:
    """Bytes of the closed loop's telemetry for ``n_frames`` frames (float64 per band and mode,
    the combined modes and commands, and per-frame scalars): what ``mkid simulate`` holds."""
    return int(n_frames * (n_band * n_modes + 2 * n_modes + n_band + 2) * 8)


def register(app: typer.Typer) -> None:
    """Add the ``mkid`` command group (``mkid bin``) to ``app``."""
    app.add_typer(mkid_app, name="mkid")
