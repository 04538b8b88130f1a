"""The paper's headline claims (H1-H14) and the verdicts the reproduction report computes.

Each claim is registered next to the study that tests it, with its thresholds written beside
it::

    @claim("H5", studies=("noise_vs_wavelength",),
           paper="Diffraction-limited PSF -> least noise at the shortest wavelength; ...",
           thresholds="reproduced: minimum at the shortest lambda for r0 = inf and the minimum "
                      "wavelength increases monotonically as r0 shrinks; partly: ...")
    def judge_h5(headlines: dict[str, dict]) -> Verdict:
        h = headlines["noise_vs_wavelength"]
        ...
        return Verdict("reproduced", numbers={"lambda_min_8cm_nm": ...}, notes=[...])

``headlines`` maps each study named in ``studies`` to its ``headline.json``; the judge must
compute its verdict from those numbers only (no re-running). :func:`judge` returns ``not run``
when a study's headline is missing, and ``error`` (with the message) when the judge raises.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable, Literal

__all__ = ["Claim", "Verdict", "CLAIMS", "claim", "judge", "load_claims", "STATUSES"]

STATUSES = ("reproduced", "partly", "not reproduced", "not run", "error")
"""What a claim's verdict can read."""
_VERDICT_STATUSES = STATUSES + ("met", "not met")  # + the goals beyond the paper (goals.py)
Status = Literal["reproduced", "partly", "not reproduced", "not run", "error", "met", "not met"]


@dataclass
class Verdict:
    """The outcome of one claim (or goal, :mod:`polypwfs.studies.goals`): a status, the numbers
    it rests on, and notes (one line each)."""

    status: Status
    numbers: dict[str, float | int | str | None] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.status not in _VERDICT_STATUSES:
            raise ValueError(f"verdict: status must be one of {', '.join(_VERDICT_STATUSES)} (got {self.status!r})")

    def to_dict(self) -> dict:
        return {"status": self.status, "numbers": dict(self.numbers), "notes": list(self.notes)}


@dataclass(frozen=True)
class Claim:
    """One headline result of the paper and how its verdict is computed.

    Attributes
    ----------
    id : str
        ``"H1"`` ... ``"H14"`` (``../shared/reference/headline_results.md``).
    paper : str
        The paper's claim, in its words where possible, with the figure or table it comes from.
    studies : tuple of str
        The studies whose ``headline.json`` the judge reads.
    thresholds : str
        The rule, in words: what counts as reproduced, partly, not reproduced.
    judge : callable
        ``judge(headlines: dict[str, dict]) -> Verdict``.
    """

    id: str
    paper: str
    studies: tuple[str, ...]
    thresholds: str
    judge: Callable[[dict[str, dict]], Verdict]


CLAIMS: dict[str, Claim] = {}
"""Registered claims by id (filled as the study modules are imported)."""


def claim(id: str, *, studies: tuple[str, ...], paper: str, thresholds: str):
    """Decorator registering ``fn(headlines) -> Verdict`` as the judge of claim ``id``."""

    def deco(fn: Callable[[dict[str, dict]], Verdict]):
        CLAIMS[id] = Claim(id, paper, tuple(studies), thresholds, fn)
        return fn

    return deco


def load_claims() -> dict[str, Claim]:
    """Import every study module (which registers its claims) and return the claims by id,
    sorted H1, H2, ... H14."""
    from . import _catalogue

    for module, _ in set(_catalogue().values()):
        importlib.import_module(f"polypwfs.studies.{module}")
    return dict(sorted(CLAIMS.items(), key=lambda kv: (len(kv[0]), kv[0])))


def judge(c: Claim, headlines: dict[str, dict | None]) -> Verdict:
    """The verdict of claim ``c`` from the studies' headlines (None: the study has not run).

    ``c`` may be a :class:`~polypwfs.studies.goals.Goal` (its ``statuses`` are ``met``, ``not
    met``, ...); a judge returning a status of the other kind gives ``error``."""
    missing = [s for s in c.studies if headlines.get(s) is None]
    if missing:
        return Verdict("not run", notes=[f"no headline for {', '.join(missing)}"])
    try:
        v = c.judge({s: headlines[s] for s in c.studies})
    except Exception as exc:  # a judge bug must not hide the other claims
        return Verdict("error", notes=[f"{type(exc).__name__}: {exc}"])
    if not isinstance(v, Verdict):
        return Verdict("error", notes=[f"judge of {c.id} returned {type(v).__name__}, not a Verdict"])
    allowed = getattr(c, "statuses", STATUSES)
    if v.status not in allowed:
        return Verdict("error", numbers=v.numbers, notes=[f"judge of {c.id} returned {v.status!r} (allowed: {', '.join(allowed[:-2])})"])
    return v
