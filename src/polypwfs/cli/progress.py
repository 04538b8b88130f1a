"""Progress display of the long commands (``run``, ``demo``, ``study``, ``og-lut``), with rich.

On a terminal: one live bar per stage with the count, the elapsed time and the time left; when a
stage ends its bar stays, showing the elapsed time. When stderr is not a terminal (a log file, a
batch job, CI) a live bar would print nothing until the end, so :class:`LineProgress` prints one
plain line per stage at every 25% and one when it ends, with the elapsed time::

    calibration: 50/100 (50%), 3.1 s elapsed, about 3.1 s left
    calibration: done, 100/100 in 6.2 s
"""

from __future__ import annotations

import time

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

__all__ = ["make_progress", "LineProgress", "console"]

console = Console(stderr=True, soft_wrap=True)
"""The console of every command's messages and progress (stderr: results go to stdout)."""

LINE_STEP = 0.25
"""Fraction of a stage between two lines of :class:`LineProgress`."""


def make_progress(out: Console | None = None) -> Progress:
    """A live progress display on a terminal, a :class:`LineProgress` otherwise."""
    out = out or console
    if not out.is_terminal:
        return LineProgress(console=out)
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("elapsed"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=out,
        transient=False,
    )


class LineProgress(Progress):
    """A rich ``Progress`` without a live display that prints plain lines (module docstring).

    Same interface as :class:`rich.progress.Progress` (``add_task``, ``update``, ``advance``), so
    the simulation code drives either without knowing which.
    """

    def __init__(self, console: Console | None = None) -> None:
        super().__init__(console=console, disable=True)
        self._printed: dict[TaskID, float] = {}
        self._t0: dict[TaskID, float] = {}

    def add_task(self, description: str, *args, **kwargs) -> TaskID:
        task = super().add_task(description, *args, **kwargs)
        self._printed[task] = 0.0
        self._t0[task] = time.perf_counter()
        return task

    def update(self, task_id: TaskID, *args, **kwargs) -> None:
        super().update(task_id, *args, **kwargs)
        self._report(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._report(task_id)

    def _report(self, task_id: TaskID) -> None:
        task = self._tasks[task_id]
        if not task.total or task_id not in self._printed or self._printed[task_id] >= 1.0:
            return
        fraction = min(task.completed / task.total, 1.0)
        elapsed = time.perf_counter() - self._t0[task_id]
        done = f"{task.completed:g}/{task.total:g}"
        if fraction >= 1.0:
            self.console.print(f"{task.description}: done, {done} in {elapsed:.1f} s", highlight=False)
            self._printed[task_id] = 1.0
        elif fraction >= self._printed[task_id] + LINE_STEP:
            left = elapsed * (1.0 - fraction) / fraction
            self.console.print(
                f"{task.description}: {done} ({fraction:.0%}), {elapsed:.1f} s elapsed, about {left:.0f} s left",
                highlight=False,
            )
            self._printed[task_id] = fraction - fraction % LINE_STEP
