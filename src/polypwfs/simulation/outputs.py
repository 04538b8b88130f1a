"""Writing a run to disk: telemetry.nc, summary.json and report.html with figures.

The report opens with what was simulated (in words), the configuration (telescope, atmosphere,
source, bands, pyramid, detector, control, seed), the package version and the date, the output
files, and a summary table; each figure's caption names the run and the file its data come from.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Mapping

import numpy as np

from .. import __version__, plots
from ..io import save_dataset, write_json
from ..report import Report
from .loop import NOISE_FREE_RATE

__all__ = ["write_run", "loop_report", "SUMMARY_COLUMNS", "describe_system", "configuration_rows", "frame_unit"]

SUMMARY_COLUMNS = {
    "run": "run",
    "strehl_k": "Strehl, long-exposure PSF",
    "strehl_k_marechal": "Strehl, Maréchal mean",
    "residual_rms_nm": "residual rms [nm]",
    "r0_tracked_cm": "r0 tracked [cm]",
    "photons_per_frame": "detected photons per frame",
    "frames": "frames",
    "wall_s": "loop time [s]",
    "frames_per_s": "frames/s",
}
"""Columns of the report's summary table: summary.json key -> header (with units). The Strehl
ratios are at ``run.metric_wavelength`` after ``run.settle_time``."""


_PROFILES = {"maunakea": "the 7-layer Maunakea profile", "single": "a single layer", "custom": "custom layers"}


def _noisy(cfg) -> bool:
    return cfg.source.magnitude is not None and cfg.detector.photon_noise


def frame_unit(cfg) -> str:
    """What a detector frame counts: detected photons (noisy) or nominal expected counts (noise-free)."""
    return "photons" if _noisy(cfg) else "nominal counts"


def _detector_text(cfg) -> str:
    det = cfg.detector
    if det.kind == "ideal":
        return "an ideal detector (each wavelength in its own band, QE 1, no dead time)"
    from ..wfs.mkid import DETECTOR_PRESETS

    preset = DETECTOR_PRESETS[det.preset or "mec"]

    def pick(name):
        value = getattr(det, name)
        return getattr(preset, name) if value is None else value

    return (
        f"the {preset.description} model (energy resolution R = {pick('energy_resolution'):g} at "
        f"{pick('resolution_wavelength') * 1e9:.0f} nm, QE {pick('quantum_efficiency'):g}, dead time "
        f"{pick('dead_time') * 1e6:g} µs, count-rate cap {pick('max_count_rate'):g} counts/pixel/s)"
    )


def _source_text(cfg) -> str:
    src = cfg.source
    if src.magnitude is None:
        return f"a noise-free {src.spectral_type} star (no photon noise; signals flux-normalised)"
    noise = "with photon noise" if cfg.detector.photon_noise else "without photon noise"
    return (
        f"a {src.spectral_type} star of magnitude {src.magnitude:g} in {src.magnitude_band} "
        f"(throughput {src.throughput:g} before the detector QE), {noise}"
    )


def describe_system(system) -> str:
    """One paragraph: what the run simulated."""
    cfg = system.config
    tel, atm, pyr, ctl = cfg.telescope, cfg.atmosphere, cfg.pyramid, cfg.control
    bands = ", ".join(system.band_names)
    ref = "the shortest band" if pyr.modulation_wavelength is None else f"{pyr.modulation_wavelength * 1e9:.0f} nm"
    return (
        f"A single-conjugate AO loop on a {tel.diameter:g} m telescope ({tel.pupil} pupil, {tel.resolution} px across) "
        f"through {_PROFILES.get(atm.profile, atm.profile)} (frozen-flow von Kármán, r0 = {atm.r0 * 100:g} cm at 500 nm, "
        f"L0 = {atm.L0:g} m). A pyramid modulated at {pyr.modulation:g} λ/D at {ref} (a fixed angle) "
        f"senses the wavefront in {len(system.band_names)} colour bands at once ({bands}), read by "
        f"{_detector_text(cfg)}; the guide star is {_source_text(cfg)}. Each band has its own reconstructor of "
        f"{system.n_modes} KL modes; the bands are combined and fed to an integrator (gain {ctl.gain:g}, "
        f"{ctl.delay}-frame delay) at {ctl.frame_rate:g} Hz for {cfg.run.duration:g} s, seed {cfg.seed}."
    )


def configuration_rows(system) -> dict:
    """The configuration as ``name: value`` rows for the report."""
    cfg = system.config
    tel, atm, src, pyr, det, ctl, dm = (
        cfg.telescope, cfg.atmosphere, cfg.source, cfg.pyramid, cfg.detector, cfg.control, cfg.dm,
    )
    wl = system.sensor.sampling.band_wavelengths
    return {
        "configuration": cfg.name,
        "telescope": f"{tel.diameter:g} m, {tel.pupil} pupil, {tel.resolution} px ({tel.pixel_scale * 100:.2f} cm/px)",
        "atmosphere": f"{atm.profile}, r0 = {atm.r0 * 100:g} cm at 500 nm, L0 = {atm.L0:g} m",
        "source": (f"{src.spectral_type}, noise-free" if src.magnitude is None
                   else f"{src.spectral_type}, {src.magnitude_band} = {src.magnitude:g}, throughput {src.throughput:g}"),
        "bands": ", ".join(f"{b} ({w * 1e9:.0f} nm)" for b, w in zip(system.band_names, wl)),
        "pyramid": f"modulation {pyr.modulation:g} λ/D, {pyr.n_pixels} px per pupil image, signal: {pyr.signal}",
        "detector": det.kind if det.kind == "ideal" else f"MKID, preset {det.preset or 'mec'}"
        + ("" if det.photon_noise else ", photon noise off"),
        "DM and modes": f"{dm.n_actuators} × {dm.n_actuators} actuators, {dm.n_modes} KL modes",
        "control": f"{ctl.frame_rate:g} Hz, gain {ctl.gain:g}, delay {ctl.delay} frames",
        "run": f"{cfg.run.duration:g} s ({cfg.n_frames} frames), metrics after {cfg.run.settle_time:g} s, "
        f"Strehl at {cfg.run.metric_wavelength * 1e6:.2f} µm",
        "seed": cfg.seed,
    }


def _summary_row(label: str, summary: Mapping, telemetry, noisy: bool) -> dict:
    row = {"run": label, **{k: v for k, v in summary.items() if not isinstance(v, list)}}
    if "r0_tracked_m" in summary:
        row["r0_tracked_cm"] = summary["r0_tracked_m"] * 100
    if noisy and "photons" in telemetry:  # noise-free counts are nominal (loop.NOISE_FREE_RATE)
        row["photons_per_frame"] = float(np.nanmean(telemetry["photons"].values.sum(axis=-1)))
    return row


def loop_report(title: str, system, results: dict, files: Mapping[str, str] | None = None, *, notes: str = "") -> Report:
    """Report of one or several loops on the same system.

    Parameters
    ----------
    title : str
    system : AOSystem
    results : dict
        ``results[label] = LoopResult``.
    files : mapping, optional
        ``files[label] = telemetry file name`` (relative to the report): linked, and named in
        the captions of the figures of that run.
    notes : str, optional
        A paragraph added after the description (what differs between the runs).
    """
    files = dict(files or {})
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    rep = Report(title, meta=f"polypwfs {__version__}, {now}")
    rep.add_text(describe_system(system))
    if notes:
        rep.add_text(notes)
    rep.add_key_values("Configuration", configuration_rows(system))
    links = {name: f"telemetry of the run '{label}' (c_band, c_poly, commands, residual, Strehl, photons per frame)"
             for label, name in files.items()}
    links["summary.json"] = "the summary table below, one entry per run, with build and loop timings"
    rep.add_links("Output files", links)
    rows = [_summary_row(k, r.summary, r.telemetry, _noisy(system.config)) for k, r in results.items()]
    columns = {k: h for k, h in SUMMARY_COLUMNS.items() if any(k in r for r in rows)}
    rep.add_table("Summary (after the settling time)", rows, columns)

    def source(labels, variables):
        names = [files.get(label, f"the run '{label}'") for label in labels]
        return f"{variables} of {', '.join(names)}"

    labels = list(results)
    tel = {k: r.telemetry for k, r in results.items()}
    lam = system.config.run.metric_wavelength * 1e6
    both = ("runs " if len(labels) > 1 else "run ") + " and ".join(f"'{k}'" for k in labels)
    rep.add_figure("strehl", f"Strehl ratio at {lam:.2f} µm vs time, {both} (Maréchal, per frame; thick: 50 ms running mean).",
                   plots.plot_strehl(tel, lam), source(labels, "strehl_k"))
    rep.add_figure("residual_rms", f"Residual wavefront rms over the pupil vs time, {both}.",
                   plots.plot_residual_rms(tel), source(labels, "residual_rms_nm"))
    strehls = ", ".join(f"'{k}' {r.summary['strehl_k']:.3f}" for k, r in results.items())
    first = next(iter(results.values()))
    rep.add_figure("psf", f"Long-exposure PSF at {lam:.2f} µm after the settling time, {both} (Strehl {strehls}).",
                   plots.plot_psf({f"{k} — SR {r.summary['strehl_k']:.3f}": r.psf for k, r in results.items()}, first.psf_sampling),
                   "the residual phase of each run (not stored)")
    cutoff = 0.5 / system.dm.pitch
    rep.add_figure("psd", f"Radially averaged residual PSD, {both}; dotted: the DM cut-off 1/(2 pitch).",
                   plots.plot_psd({k: (r.psd_frequency, r.psd) for k, r in results.items()}, cutoff),
                   "the residual phase of each run (not stored)")
    last = labels[-1]
    unit = frame_unit(system.config)
    nominal = "" if _noisy(system.config) else (
        f" Noise-free run: the counts are those of a nominal {NOISE_FREE_RATE:.0e} photons/s entering the pyramid "
        "(only the shape is meaningful)."
    )
    rep.add_figure("frames", f"Run '{last}': PWFS detector frame per colour band, the last frame of the run, in {unit} per pixel.{nominal}",
                   plots.plot_frames(results[last].frames, system.band_names, unit),
                   source([last], "photons (the per-band totals)"))
    return rep


def write_run(out: str | Path, system, result, *, report: bool = True) -> None:
    """Write ``telemetry.nc``, ``summary.json`` and (optionally) ``report.html`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_dataset(result.telemetry, out / "telemetry.nc")
    write_json(out / "summary.json", result.summary)
    if report:
        name = system.config.name
        loop_report(f"polypwfs run: {name}", system, {name: result}, {name: "telemetry.nc"}).write(out)
