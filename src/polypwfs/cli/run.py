"""``polypwfs run`` and ``polypwfs demo``: closed loops from a configuration."""

from __future__ import annotations

from contextlib import nullcontext

from pathlib import Path
import typer
from rich.progress import Progress, TaskID

from ..config import ConfigError, SystemConfig, load_config, load_preset
from . import check_output_dir, fail
from .progress import console, make_progress


def run_with_progress(config, *, label: str = "", progress: Progress | None = None, **kwargs):
    """Build and run one loop with progress bars; returns (system, LoopResult)."""
    from ..simulation.loop import build, run

    own = progress is None
    progress = progress or make_progress()
    tasks: dict[str, TaskID] = {}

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



def check_resources(config: SystemConfig, out: Path, *, what: str = "building and running the system") -> None:
    """Before any work: the memory the build and run need, and a writable ``--out`` folder."""
    from ..memory import build_memory, check_memory

    try:
        check_memory(build_memory(config), what)
    except ValueError as exc:
        fail(exc)
    check_output_dir(out, "--out")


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
        check_resources(cfg, out)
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
            fail(str(exc).replace("preset: ", "--preset: ", 1))
        check_resources(cfg, out)
        console.print(
            f"{cfg.name}: build, look-up table, then two closed loops of {cfg.n_frames} frames "
            f"(tracking only, tracking + compensation); about {DEMO_SECONDS} s on 2 free cores for the demo preset",
            highlight=False,
        )
        path = run_demo(cfg, out, progress=make_progress())
        console.print(f"wrote {path}")


__all__ = ["register", "run_with_progress", "fail", "check_resources"]
