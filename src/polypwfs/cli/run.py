"""``polypwfs run`` and ``polypwfs demo``: closed loops from a configuration."""

from __future__ import annotations

from contextlib import nullcontext

from pathlib import Path
import typer
from rich.progress import Progress

from ..config import ConfigError, load_config, load_preset
from .progress import console, make_progress


def run_with_progress(config, *, label: str = "", progress: Progress | None = None, **kwargs):
    """Build and run one loop with progress bars; returns (system, LoopResult)."""
    from ..simulation.loop import build, run

    own = progress is None
    progress = progress or make_progress()
    tasks: dict[str, int] = {}

    def on_build(stage: str, done: int, total: int) -> None:
        key = f"{label}{stage}"
        if key not in tasks:
            tasks[key] = progress.add_task(key, total=total)
        progress.update(tasks[key], completed=done)

    ctx = progress if own else nullcontext()
    with ctx:
        system = build(config, progress=on_build)
        loop_task = progress.add_task(f"{label}closed loop", total=config.n_frames)
        result = run(system, progress=lambda d, n: progress.update(loop_task, completed=d), **kwargs)
    return system, result



def fail(message: str) -> None:
    """Print one line to stderr and exit with status 2."""
    console.print(f"[red]error:[/red] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def register(app: typer.Typer) -> None:
    @app.command("run")
    def run_cmd(
        config: Path = typer.Argument(..., help="YAML configuration file (or a preset name)"),
        out: Path = typer.Option(Path("run-out"), "--out", help="output folder"),
        report: bool = typer.Option(True, help="write report.html with figures"),
    ) -> None:
        """Run a closed loop and write telemetry.nc, summary.json (and report.html)."""
        from ..simulation.outputs import write_run

        try:
            cfg = load_config(config)
        except ConfigError as exc:
            fail(str(exc))
        console.print(
            f"{cfg.name}: building the system, then {cfg.n_frames} frames at {cfg.control.frame_rate:g} Hz; "
            "the bars show the time left",
            highlight=False,
        )
        system, result = run_with_progress(cfg, lut_cache=out / "cache")
        write_run(out, system, result, report=report)
        console.print(f"K-band Strehl {result.summary['strehl_k']:.3f}; wrote {out}/telemetry.nc, summary.json")

    @app.command("demo")
    def demo_cmd(
        out: Path = typer.Option(Path("demo-out"), "--out", help="output folder"),
        preset: str = typer.Option("demo", help="preset to run"),
    ) -> None:
        """Small polychromatic closed loop with optical-gain tracking, through the MKID detector with
        photon noise; writes report.html, summary.json and two telemetry files (about 30 s on 2 cores)."""
        from ..simulation.demo import DEMO_SECONDS, run_demo

        try:
            cfg = load_preset(preset)
        except ConfigError as exc:
            fail(str(exc))
        console.print(
            f"{cfg.name}: build, look-up table, then two closed loops of {cfg.n_frames} frames "
            f"(tracking only, tracking + compensation); about {DEMO_SECONDS} s on 2 free cores for the demo preset",
            highlight=False,
        )
        path = run_demo(cfg, out, progress=make_progress())
        console.print(f"wrote {path}")


__all__ = ["register", "run_with_progress", "fail"]
