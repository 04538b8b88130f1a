"""``polypwfs sweep`` and ``polypwfs study``: parameter grids on dask.distributed.

Results go to stdout (one JSON document), progress and log lines to stderr: a rich progress
bar on a terminal, one line per finished case otherwise.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Callable

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from . import check_output_dir
from .run import fail

console = Console(stderr=True)

__all__ = ["register", "sweep_progress"]


def _check_cluster(workers: int | None, scheduler: str | None) -> None:
    if workers is not None and scheduler is not None:
        fail("--workers: not with --scheduler (the cluster's workers are used)")
    if workers is not None and not 1 <= workers <= 4096:
        fail(f"--workers: must be between 1 and 4096 (got {workers})")
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        fail(f"--scheduler: must be an address like tcp://HOST:8786 (got {scheduler!r})")


class sweep_progress:
    """Progress of a sweep on stderr: a rich bar (done/total, failed, ETA) on a terminal, one
    line per finished case otherwise. Use as ``with sweep_progress(name) as p: run_sweep(..., progress=p)``."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.tty = console.is_terminal
        self.progress: Progress | None = None
        self.task: TaskID | None = None
        self.t0 = time.perf_counter()
        self.dashboard_shown = False

    def __enter__(self) -> Callable[[dict], None]:
        if self.tty:
            self.progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("failed {task.fields[failed]}"), TimeElapsedColumn(), TextColumn("ETA"),
                TimeRemainingColumn(), console=console,
            )
            self.progress.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.__exit__(*exc)

    def __call__(self, event: dict) -> None:
        kind = event["event"]
        if kind == "start":
            if event["dashboard"] and not self.dashboard_shown:
                self.dashboard_shown = True
                console.print(f"dask dashboard: {event['dashboard']} (served when bokeh is installed)", highlight=False)
            if self.progress is not None and self.task is None:
                self.task = self.progress.add_task(self.name, total=event["total"], completed=event["done"], failed=0)
            elif self.progress is None and not self.dashboard_shown:
                console.print(f"{self.name}: {event['total']} cases, {event['done']} already done", highlight=False)
        elif kind == "case":
            if self.progress is not None and self.task is not None:  # the bar exists from "start" on
                self.progress.update(self.task, completed=event["done"], failed=event["failed"])
                if event["error"]:
                    self.progress.console.print(f"[red]failed[/red] {event['label']}: {event['error']}", highlight=False)
            else:
                elapsed = time.perf_counter() - self.t0
                state = f"FAILED {event['error']}" if event["error"] else "ok"
                console.print(
                    f"[{event['done']}/{event['total']}] {state}  {event['label']}  (failed {event['failed']}, {elapsed:.0f} s)",
                    highlight=False, soft_wrap=True,
                )
        elif kind == "warning":
            console.print(f"[yellow]warning:[/yellow] {event['message']}", highlight=False, soft_wrap=True)


def _finish(results, extra: dict | None = None) -> None:
    summary = json.loads(results.attrs["summary"])
    console.print(
        f"{summary['cases']} cases: {summary['computed']} computed, {summary['resumed']} already done, "
        f"{summary['failed']} failed; {summary['calibrations']} calibrations; {summary['wall_s']:.1f} s",
        highlight=False,
    )
    doc = {"summary": summary, **(extra or {})}
    sys.stdout.write(json.dumps(doc, indent=1) + "\n")
    sys.stdout.flush()
    if summary["failed"]:
        raise typer.Exit(code=1)


def _study_help() -> str:
    from ..studies import list_studies

    return "study to run: " + "; ".join(f"{name} ({doc})" for name, doc in list_studies().items())


def register(app: typer.Typer) -> None:
    workers_opt = typer.Option(None, "--workers", help="local worker processes, 1 thread each (default: one per core)")
    scheduler_opt = typer.Option(None, "--scheduler", help="address of a running dask scheduler, tcp://HOST:8786")
    cache_opt = typer.Option(None, "--cache", help="folder of built systems shared between sweeps (default OUT/cache)")

    @app.command("sweep")
    def sweep_cmd(
        spec: Path = typer.Argument(..., help="sweep spec (YAML): base, set, grid, zip, repeats, hooks, save"),
        out: Path = typer.Option(..., "--out", help="output folder (re-running resumes it)"),
        workers: int = workers_opt,
        scheduler: str = scheduler_opt,
        cache: Path = cache_opt,
    ) -> None:
        """Run a parameter sweep on a local or remote dask cluster; writes OUT/results.nc."""
        from ..sweep import SpecError, load_spec, run_sweep
        from ..sweep.engine import check_spec

        _check_cluster(workers, scheduler)
        try:
            parsed, root = load_spec(spec)
            check_spec(parsed, root)
        except SpecError as exc:
            fail(f"{spec}: {exc}")
        check_output_dir(out, "--out")
        with sweep_progress(parsed.name) as progress:
            results = run_sweep(spec, out, workers=workers, scheduler=scheduler, cache=cache, progress=progress)
        _finish(results, {"results": str(Path(out) / "results.nc")})

    @app.command("study", help="Run a study of the paper on the sweep engine; resumable; prints its results (JSON).")
    def study_cmd(
        name: str = typer.Argument(..., help=_study_help()),
        out: Path = typer.Option(None, "--out", help="output folder (re-running resumes it) [required]"),
        size: str = typer.Option("full", "--size", help="full (the paper's system) or ci (the small demo system)"),
        workers: int = workers_opt,
        scheduler: str = scheduler_opt,
        cache: Path = cache_opt,
        partial: bool = typer.Option(False, "--partial", help="run no case: analyse the cases already in --out "
                                     "(missing ones NaN) into NAME.partial.json and NAME.partial.png"),
    ) -> None:
        from ..io import write_json
        from ..studies import Study, get_study

        if size not in ("full", "ci"):
            fail(f"--size: must be 'full' or 'ci' (got {size!r})")
        try:
            study = get_study(name)
        except ValueError as exc:
            fail(str(exc))
        _check_cluster(workers, scheduler)
        if out is None:
            fail("--out: required (the folder of the study's cases and results)")
        check_output_dir(out, "--out")
        if partial:
            if not isinstance(study, Study):
                fail(f"--partial: study {name} is not a sweep (it resumes through its own files); run it without --partial")
            if workers is not None or scheduler is not None or cache is not None:
                fail("--workers/--scheduler/--cache: --partial runs no case")
            try:
                table, _ = study.partial(out, size=size)
            except ValueError as exc:
                fail(str(exc))
            sys.stdout.write(json.dumps(table, indent=1) + "\n")
            return
        if not isinstance(study, Study):  # a function study: it runs here, resumable through its own files
            if workers is not None or scheduler is not None or cache is not None:
                fail(f"--workers/--scheduler/--cache: study {name} is not a sweep; it runs in this process")
            table = study(out, size=size, progress=lambda key, done, total: console.print(f"[{done}/{total}] {key}", highlight=False))
            write_json(Path(out) / "results.json", table)
            sys.stdout.write(json.dumps(table, indent=1) + "\n")
            return
        with sweep_progress(name) as progress:
            table, results = study.run(out, size=size, workers=workers, scheduler=scheduler, cache=cache, progress=progress)
        write_json(Path(out) / "results.json", table)
        _finish(results, {"results": table})

