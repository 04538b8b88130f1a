"""``polypwfs reproduce``: every paper study and those beyond it, the verdicts of H1-H14 and of
the goals of issue #10, and the report.

Progress goes to stderr (one line per study; each sweep's bar or case lines, as ``polypwfs
study``), the verdicts to stdout as one JSON document ``{"H1": "reproduced", ...,
"adc_feedback/converges": "met", ...}`` (claims, then goals). Exit status 0 when every study
ran, 1 when one failed (after all of them ran), 2 for bad input.
"""

from __future__ import annotations

from typing import Callable

import json
import sys
from pathlib import Path

import typer

from . import check_output_dir
from .run import fail
from .sweep import _check_cluster, console, sweep_progress

__all__ = ["register"]


class _ReproduceProgress:
    """Study lines, and a :class:`sweep_progress` for the sweep of the study that runs."""

    def __init__(self) -> None:
        self.sweep: sweep_progress | None = None
        self.handler: Callable[[dict], None] | None = None

    def _close(self) -> None:
        if self.sweep is not None:
            self.sweep.__exit__(None, None, None)
            self.sweep = self.handler = None

    def __call__(self, event: dict) -> None:
        kind = event["event"]
        if kind == "study":
            where = f"[{event['index']}/{event['total']}] {event['name']}"
            state = event["state"]
            if state == "start":
                console.print(f"{where}: running", highlight=False)
                self.sweep = sweep_progress(event["name"])
                self.handler = self.sweep.__enter__()
                return
            self._close()
            extra = f" in {event['wall_s']:.1f} s" if event.get("wall_s") is not None else ""
            colour = {"failed": "red", "done": "green", "resumed": "green"}.get(state, "dim")
            why = f": {event['error']}" if event.get("error") else ""
            console.print(f"{where}: [{colour}]{state}[/{colour}]{extra}{why}", highlight=False, soft_wrap=True)
        elif kind == "step":
            console.print(f"  [{event['done']}/{event['total']}] {event['key']}", highlight=False)
        elif self.handler is not None:
            self.handler(event)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._close()


def register(app: typer.Typer) -> None:
    @app.command("reproduce", help="Run every study of the paper, then those beyond it (issue #10; resumable), judge "
                                   "H1-H14 and the goals, write OUT/index.html.")
    def reproduce_cmd(
        out: Path = typer.Option(None, "--out", help="output folder: one sub-folder per study, verdicts.json, index.html "
                                                     "(re-running resumes it) [required]"),
        size: str = typer.Option("full", "--size", help="full (the paper's systems) or ci (the same protocols, small)"),
        workers: int = typer.Option(None, "--workers", help="local worker processes, 1 thread each (default: one per core)"),
        scheduler: str = typer.Option(None, "--scheduler", help="address of a running dask scheduler, tcp://HOST:8786"),
        only: str = typer.Option(None, "--only", help="comma-separated studies to run this time, of the paper or beyond "
                                                      "it (the others' existing results are still judged)"),
        paper_only: bool = typer.Option(False, "--paper-only", help="do not run the studies beyond the paper (their "
                                                                    "existing results are still shown)"),
        cache: Path = typer.Option(None, "--cache", help="folder of built systems shared by the sweeps (default OUT/cache)"),
    ) -> None:
        from ..reproduce import SIZES, check_only, reproduce

        if size not in SIZES:
            fail(f"--size: must be 'full' or 'ci' (got {size!r})")
        _check_cluster(workers, scheduler)
        try:
            check_only(only, paper_only)
        except ValueError as exc:
            fail(f"--{exc}".replace("not with paper_only", "not with --paper-only"))
        if out is None:
            fail("--out: required (the folder of the reproduction)")
        check_output_dir(out, "--out")
        try:
            with _ReproduceProgress() as progress:
                doc = reproduce(out, size=size, workers=workers, scheduler=scheduler, only=only, progress=progress,
                                cache=cache, paper_only=paper_only)
        except ValueError as exc:  # the folder holds the other size
            text = str(exc)
            fail(f"--{text}" if text.startswith("size:") else text)
        for cid, v in doc["claims"].items():
            console.print(f"{cid:>4}  {v['status']:<15} {v['title']}", highlight=False, soft_wrap=True)
        goals = {gid: g["status"] for b in doc["beyond"].values() for gid, g in b["goals"].items()}
        for gid, status in goals.items():
            console.print(f"      {status:<15} {gid}", highlight=False, soft_wrap=True)
        console.print(f"report: {Path(out) / 'index.html'}", highlight=False)
        verdicts = {cid: v["status"] for cid, v in doc["claims"].items()} | goals
        sys.stdout.write(json.dumps(verdicts, indent=1) + "\n")
        sys.stdout.flush()
        if doc["failed"]:
            console.print(f"[red]failed studies:[/red] {', '.join(doc['failed'])}", highlight=False)
            raise typer.Exit(code=1)
