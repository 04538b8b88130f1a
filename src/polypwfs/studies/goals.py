"""The studies beyond the paper (issue #10) in the reproduction report, and their goals.

The paper's claims H1-H14 are judged in :mod:`polypwfs.studies.claims`; the studies that go
beyond the paper (dispersion and the ADC, pyramid glass, star colour, NCPA, segment phasing,
the flattened pyramid) test no claim of the paper, but issue #10 sets some of them a goal
("residual chromatic tilt below 0.1 lambda_Z/D within 10 s", "unambiguous capture over at
least +-2 um with the four bands", ...). Each such study registers, next to its code:

* its description, once, on a function turning its ``headline.json`` into the rows the report
  shows (a label, a value, a unit):

  ```python
  @beyond("adc_feedback", title="ADC feedback from the chromatic tilt",
          issue="Item 2: start with the ADC set for the wrong zenith angle ...")
  def report_rows(h: dict) -> list[tuple[str, object, str]]:
      return [("residual chromatic tilt, start", h["feedback"]["tilt_start"], "lambda_Z/D"), ...]
  ```

* each goal the issue sets, with its rule in words, on a judge computing ``met`` / ``not met``
  from the headline numbers only (as the claims' judges do):

  ```python
  @goal("adc_feedback/converges", study="adc_feedback", source="issue #10, item 2",
        text="Residual chromatic tilt below 0.1 lambda_Z/D within 10 s, photon noise at H = 10.",
        rule="met: ...; otherwise not met")
  def _converges(headlines: dict[str, dict]) -> Verdict: ...
  ```

A goal is ``not run`` when its study has no headline and ``error`` when the judge raises or
returns a status other than ``met`` / ``not met`` (:func:`judge_goal`). A study without a goal
in the issue (a measurement: pupil dispersion, the flattened pyramid) is shown with its numbers
and no verdict.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

from .claims import Verdict, judge

__all__ = ["Goal", "BeyondStudy", "GOALS", "BEYOND_STUDIES", "GOAL_STATUSES", "goal", "beyond", "judge_goal",
           "overall_status", "load_goals", "Row"]

GOAL_STATUSES = ("met", "not met", "not run", "error")
"""What a goal's verdict can read (the judge itself returns ``met`` or ``not met``)."""

Row = tuple[str, object, str]
"""One line of a study's table in the report: (quantity, value, unit; ``""`` if none)."""


@dataclass(frozen=True)
class Goal:
    """A goal issue #10 sets one study beyond the paper, and how it is judged.

    Attributes
    ----------
    id : str
        ``"STUDY/what"``, e.g. ``"adc_feedback/converges"`` (unique; never an ``H`` id).
    study : str
        The study whose ``headline.json`` the judge reads.
    text : str
        The goal, in the issue's words.
    source : str
        Where the issue sets it (``"issue #10, item 2"``, ``"issue #10, Tests"``), and what we
        decided where the issue gives no number.
    rule : str
        The rule, in words: what counts as met.
    judge : callable
        ``judge(headlines: dict[str, dict]) -> Verdict`` with status ``met`` or ``not met``.
    """

    id: str
    study: str
    text: str
    source: str
    rule: str
    judge: Callable[[dict[str, dict]], Verdict]

    @property
    def studies(self) -> tuple[str, ...]:
        return (self.study,)

    @property
    def statuses(self) -> tuple[str, ...]:
        return GOAL_STATUSES


@dataclass(frozen=True)
class BeyondStudy:
    """A study beyond the paper as the report shows it: a title, what issue #10 asks of it, and
    ``rows(headline) -> list[Row]`` (the headline numbers with readable labels and units)."""

    name: str
    title: str
    issue: str
    rows: Callable[[dict], list[Row]]


GOALS: dict[str, Goal] = {}
"""Registered goals by id (filled as the study modules are imported)."""

BEYOND_STUDIES: dict[str, BeyondStudy] = {}
"""Registered descriptions of the studies beyond the paper, by study name."""


def goal(id: str, *, study: str, text: str, source: str, rule: str):
    """Decorator registering ``fn(headlines) -> Verdict("met" | "not met")`` as the judge of goal ``id``."""
    if not id.startswith(f"{study}/"):
        raise ValueError(f"goal: id must start with the study's name and '/' (got {id!r} for {study!r})")

    def deco(fn: Callable[[dict[str, dict]], Verdict]):
        GOALS[id] = Goal(id, study, text, source, rule, fn)
        return fn

    return deco


def beyond(name: str, *, title: str, issue: str):
    """Decorator registering ``rows(headline) -> list[Row]`` as the report's table of study ``name``."""

    def deco(fn: Callable[[dict], list[Row]]):
        BEYOND_STUDIES[name] = BeyondStudy(name, title, issue, fn)
        return fn

    return deco


def load_goals() -> tuple[dict[str, BeyondStudy], dict[str, Goal]]:
    """Import every study module (which registers the descriptions and goals); both registries."""
    from . import _catalogue

    for module, _ in set(_catalogue().values()):
        importlib.import_module(f"polypwfs.studies.{module}")
    return dict(BEYOND_STUDIES), dict(GOALS)


def judge_goal(g: Goal, headline: dict | None) -> Verdict:
    """The verdict of goal ``g`` from its study's headline (None: the study has not run)."""
    return judge(g, {g.study: headline})  # not run / error / a claim's status: as for the claims


def overall_status(statuses: list[str]) -> str | None:
    """One status for a study from its goals' (None when it has no goal): ``error`` or
    ``not run`` if any reads so, else ``not met`` if any is not met, else ``met``."""
    if not statuses:
        return None
    for s in ("error", "not run", "not met"):
        if s in statuses:
            return s
    return "met"
