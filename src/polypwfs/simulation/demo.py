"""``polypwfs demo``: a small polychromatic closed loop with optical-gain tracking and a report.

One calibrated system runs the same turbulence twice: with OG tracking only (the estimate is
recorded, nothing compensated) and with tracking + compensation (1/g per band and mode, then
the band weights). The report shows K-band Strehl and residual rms vs time for both, the PSFs,
the PWFS frames per band, the measured OG ratios against the look-up table, and r0 vs time.
"""

from __future__ import annotations

from contextlib import nullcontext

from pathlib import Path

import numpy as np

from .. import plots
from ..config import SystemConfig
from ..io import write_json
from ..optical_gain.compensation import OpticalGainCompensator
from ..optical_gain.lut import load_or_build_lut
from ..optical_gain.tracking import lut_ratios
from .loop import build, run
from .outputs import loop_report

__all__ = ["run_demo", "tracked_runs", "TELEMETRY_FILES", "OUTPUT_FILES"]


def _r0_grid(cfg: SystemConfig) -> np.ndarray:
    og = cfg.optical_gain
    return np.geomspace(og.r0_min, og.r0_max, og.r0_points)


def tracked_runs(cfg: SystemConfig, out: Path, progress=None) -> tuple:
    """Build once, then run 'tracking only' and 'tracking + compensation' on the same turbulence.

    Returns ``(system, lut, {label: (LoopResult, TrackingRecord)})``.
    """
    tasks: dict[str, int] = {}

    def on_build(stage: str, done: int, total: int) -> None:
        if progress is None:
            return
        if stage not in tasks:
            tasks[stage] = progress.add_task(stage, total=total)
        progress.update(tasks[stage], completed=done)

    system = build(cfg, progress=on_build)
    on_build("OG look-up table", 0, 1)
    lut = load_or_build_lut(cfg, _r0_grid(cfg), out / "cache", basis=system.basis)
    on_build("OG look-up table", 1, 1)
    runs = {}
    for label, compensate in (("no compensation", False), ("OG compensation", True)):
        system.reset(**{"optical_gain.compensation": compensate, "optical_gain.tracking": True})
        comp = OpticalGainCompensator(system, lut)
        task = progress.add_task(f"loop: {label}", total=cfg.n_frames) if progress else None
        result = run(
            system,
            step_hook=comp,
            progress=(lambda d, n, task=task: progress.update(task, completed=d)) if progress else None,
        )
        result.summary["r0_tracked_m"] = float(np.mean(comp.record.r0[len(comp.record.r0) // 2 :])) if comp.record.r0 else float("nan")
        runs[label] = (result, comp.record)
    return system, lut, runs


DEMO_SECONDS = 30
"""Wall time of ``polypwfs demo`` with the demo preset on the 2-core development machine
(measured 24-39 s under load, CHANGELOG), printed before it starts."""

TELEMETRY_FILES = {
    "no compensation": "telemetry_no_compensation.nc",
    "OG compensation": "telemetry_OG_compensation.nc",
}
"""The demo's two runs and their telemetry files (the ``telemetry.nc`` layout of ``polypwfs run``)."""

OUTPUT_FILES = {
    "report.html": "the report: what was simulated, the configuration, the summary table and the figures",
    "summary.json": "per-run summary (Strehl, residual rms, tracked r0, timings), keyed by run label",
    **{name: f"telemetry of the run '{label}'" for label, name in TELEMETRY_FILES.items()},
    "*.png": "the report's figures (strehl, residual_rms, psf_*, psd, frames, og_ratios, r0_track)",
    "cache/og-lut-KEY.nc": "the optical-gain look-up table, reused by later runs of the same system",
}
"""Every file :func:`run_demo` writes (README, docs/simulation.md)."""

_NOTES = (
    "Two runs on identical turbulence and photon noise. 'no compensation': the optical-gain tracker "
    "runs (LSQ ratios of the per-band reconstructions, r0 fitted on the OG look-up table) but nothing "
    "is applied. 'OG compensation': the tracked optical gains are compensated (1/g per band and mode) "
    "and the bands weighted by their noise before the polychromatic combination."
)


def run_demo(cfg: SystemConfig, out: str | Path, progress=None) -> Path:
    """Run the demo and write the files of :data:`OUTPUT_FILES` into ``out``; returns report.html."""
    from ..io import save_dataset

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = progress if progress is not None else nullcontext()
    with ctx:
        system, lut, runs = tracked_runs(cfg, out, progress)
    results = {k: v[0] for k, v in runs.items()}
    files = {label: TELEMETRY_FILES[label] for label in results}
    rep = loop_report(f"polypwfs demo: {cfg.name}", system, results, files, notes=_NOTES)

    label = "OG compensation"
    record = runs[label][1]
    g = lut["optical_gain"].values  # (r0, band, mode)
    r0 = lut["r0"].values
    true_idx = int(np.argmin(np.abs(np.log(r0 / cfg.atmosphere.r0))))
    expected = lut_ratios(g[true_idx])
    if record.ratios is not None:
        rep.add_figure(
            "og_ratios",
            f"Run '{label}': optical-gain ratios to {system.band_names[-1]} per radial order, measured by the "
            f"tracker over its last window (solid) vs the look-up table at the true r0 = "
            f"{r0[true_idx] * 100:.1f} cm (dashed; the grid point nearest {cfg.atmosphere.r0 * 100:g} cm).",
            plots.plot_og_ratios(record.ratios, expected, system.band_names),
            f"c_band of {files[label]} (the tracker's window) and the look-up table in cache/",
        )
    if record.r0:
        rep.add_figure(
            "r0_track",
            f"Run '{label}': r0 fitted on the optical-gain look-up table at each tracker update vs time.",
            plots.plot_r0_track(np.array(record.time), np.array(record.r0), cfg.atmosphere.r0),
            f"c_band of {files[label]}, one fit per update period",
        )
    summary = {label: r.summary for label, r in results.items()}
    write_json(out / "summary.json", summary)
    for label, r in results.items():
        save_dataset(r.telemetry, out / files[label])
    return rep.write(out)
