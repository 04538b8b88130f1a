"""Reproduce the paper: run every paper study, judge the headline claims H1-H14, write a report.

``reproduce(out, size)`` runs the studies of :data:`ORDER` (cheapest first), then the studies
beyond the paper of :data:`BEYOND` (issue #10; not with ``paper_only``), each into
``OUT/NAME`` (a study that analyses another study's runs, ``SOURCE``, runs its sweep in
``OUT/SOURCE``, so the runs are shared), on one dask client for the whole reproduction, then
judges every registered claim (:mod:`polypwfs.studies.claims`) and every goal of the studies
beyond the paper (:mod:`polypwfs.studies.goals`) from the studies' ``headline.json`` and writes,
atomically, ``OUT/verdicts.json`` and ``OUT/index.html``.

* **Resumable.** A finished study (its ``headline.json`` newer than its ``results.nc`` and every
  case of its spec in ``cases/`` with no failure) is not run again; an interrupted one resumes
  its cases (the sweep engine skips the written ones).
* **Failures isolated.** A study that raises is recorded (one line in ``verdicts.json``, the
  traceback in ``OUT/NAME/error.txt``) and the next one starts; its claims read ``error``. A
  study the package does not have (yet) is ``not run``, and so are its claims.
* **One size per folder.** ``OUT/reproduction.json`` records the size at the first call; a call
  with the other size is refused, so ci and full headlines never mix in one report.

The verdicts are computed by each claim's judge from the headline numbers only
(``docs/reproduce.md``).
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import logging
import math
import os
import subprocess
import time
import traceback
from contextlib import ExitStack
from pathlib import Path
from typing import Any, Callable
from urllib.parse import quote

from .io import atomic_path, write_json

__all__ = ["ORDER", "BEYOND", "CLAIM_TITLES", "SIZES", "reproduce", "check_only", "study_finished", "render_html",
           "judge_beyond"]

SIZES = ("ci", "full")

ORDER: tuple[str, ...] = (
    "dispersion",  # H3: refractive index formulas, no optics (seconds)
    "case1_bands",  # H14: band edges from R0 = 19 (seconds)
    "flux_gain",  # H1, H2: photometry of spectral types (seconds)
    "og_curves",  # H4: convolutional OG of 4 bands x 2 r0 (one PSF model each)
    "og_band_edges",  # H13: OG look-up tables at band centres and edges
    "poly_weights",  # H6: interaction matrices of Z, J, H
    "noise_vs_wavelength",  # H5: interaction matrices over 0.8-1.8 um x 4 r0
    "ratios_noise",  # H10: two noisy loops (1 s and 30 s)
    "og_tracking",  # H7-H9: 44 noise-free loops of 4 s
    "limiting_magnitude",  # H11: ~100 noisy loops (magnitudes x sensors x r0 x compensation)
    "residual_psd",  # H12: analyses limiting_magnitude's runs (SOURCE): nothing new to compute
)
"""The paper's studies in the order they run: cheapest first, so a short session or an
interrupted reproduction has the most claims judged; ``residual_psd`` after its source."""

BEYOND: tuple[str, ...] = (
    "adc_residual",  # ADC model evaluation (seconds)
    "star_colour",  # interaction matrices of 7 spectral types
    "flattened_pyramid",  # responses of 4 flattenings x 2 band sets
    "segment_phasing",  # Keck pupil piston scans, photon-noise trials
    "ncpa",  # one OG-tracked loop, static nulls about its residual screens
    "adc_feedback",  # two closed loops with photon noise (10 s and 2 s at full size)
    "pupil_dispersion",  # responses of 4 glasses, 24 registrations, super-resolution
)
"""The studies beyond the paper (issue #10), run after the paper's, roughly cheapest first
(``docs/reproduce.md`` has their cost at each size); ``paper_only`` skips them."""

CLAIM_TITLES: dict[str, tuple[str, tuple[str, ...]]] = {
    "H1": ("Z+Y+J+H gives 2.0-4.5x the flux of H alone (A0 to M)", ("flux_gain",)),
    "H2": ("~20k photons/pixel/s at 10th mag; ND filter above ~12th", ("flux_gain",)),
    "H3": ("0.40 arcsec of dispersion, 640-1650 nm, 45 deg zenith", ("dispersion",)),
    "H4": ("OG smaller at shorter lambda and r0; Z < 0.5 at 8 cm", ("og_curves",)),
    "H5": ("Noise minimum moves to longer lambda as r0 shrinks", ("noise_vs_wavelength",)),
    "H6": ("Optimal weights < equal weights < best single band", ("poly_weights",)),
    "H7": ("r0 tracked stably at 8 cm; 4-6 bands better at 16 cm", ("og_tracking",)),
    "H8": ("OG compensation: about +0.1 K-band SR at 8 cm, ~0 at 16 cm", ("og_tracking",)),
    "H9": ("250 Hz, 8 cm: SR < 0.2 uncompensated, > 0.5 compensated", ("og_tracking",)),
    "H10": ("TLS removes the LSQ bias of noisy OG ratios; 30 s smoother", ("ratios_noise",)),
    "H11": ("Polychromatic: >= 1 mag over H, ~2 mag over Z", ("limiting_magnitude",)),
    "H12": ("Residual PSD: poly lower than H (x1.8-2.2) and Z (x3.8-4.5)", ("residual_psd",)),
    "H13": ("OG error between band centre and edges (table)", ("og_band_edges",)),
    "H14": ("Colour bands from R0 = 19 (Case 1 table)", ("case1_bands",)),
}
"""Short title of each headline claim (``reference/headline_results.md``) and the studies that
test it: the report lists all fourteen even before a study registers its claim."""

_BADGE = {
    "reproduced": "#1a7f37", "partly": "#b35900", "not reproduced": "#c62828", "not run": "#6b7280",
    "error": "#7b3fc4",
}
_GOAL_BADGE = {"met": "#1a7f37", "not met": "#c62828", "not run": "#6b7280", "error": "#7b3fc4",
               "no goal": "#57606a"}


# --------------------------------------------------------------------------- checks
def check_only(only, paper_only: bool = False) -> tuple[str, ...] | None:
    """``only`` (names, or one comma-separated string) as a tuple of studies of :data:`ORDER`
    and :data:`BEYOND` (only those of :data:`ORDER` with ``paper_only``), or None.

    Raises ``ValueError("only: ...")`` naming an unknown study and the allowed names.
    """
    if only is None:
        return None
    allowed = ORDER if paper_only else ORDER + BEYOND
    names = [n.strip() for n in (only.split(",") if isinstance(only, str) else only)]
    names = [n for n in names if n]
    if not names:
        raise ValueError(f"only: give at least one study (allowed: {', '.join(allowed)})")
    beyond = [n for n in names if n in BEYOND]
    if paper_only and beyond:
        raise ValueError(f"only: {', '.join(map(repr, beyond))} {'is' if len(beyond) == 1 else 'are'} beyond the paper, "
                         f"not with paper_only (allowed: {', '.join(allowed)})")
    unknown = [n for n in names if n not in allowed]
    if unknown:
        raise ValueError(f"only: unknown study {', '.join(map(repr, unknown))} (allowed: {', '.join(allowed)})")
    return tuple(names)


def _check_args(size: str, workers, scheduler, client) -> None:
    if size not in SIZES:
        raise ValueError(f"size: must be 'ci' or 'full' (got {size!r})")
    if workers is not None and scheduler is not None:
        raise ValueError("workers: not with scheduler (the cluster's workers are used)")
    if client is not None and (workers is not None or scheduler is not None):
        raise ValueError("client: not with workers or scheduler")
    if workers is not None and not (isinstance(workers, int) and 1 <= workers <= 4096):
        raise ValueError(f"workers: must be an integer between 1 and 4096 (got {workers!r})")


def _check_size_marker(out: Path, size: str) -> None:
    """Refuse a folder made with the other size; record the size on the first call."""
    marker = out / "reproduction.json"
    if marker.exists():
        try:
            have = json.loads(marker.read_text()).get("size")
        except (OSError, ValueError, AttributeError):
            have = None
        if have is not None and have != size:
            raise ValueError(f"size: {str(out)!r} holds a --size {have} reproduction; resume it with --size {have} "
                             f"or give another --out for --size {size}")
        if have == size:
            return
    write_json(marker, {"size": size, "created": _now()})


# --------------------------------------------------------------------------- state on disk
def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _sweep_dir(out: Path, study) -> Path:
    return out / (study.source or study.name)


_CHECKOUT_S = 2.0
"""Slack of the "headline newer than results.nc" test: a fresh clone writes both files within
the same checkout, in either order."""


def study_finished(out: Path, name: str, study, size: str) -> bool:
    """Whether ``OUT/NAME`` holds a finished study that need not run again.

    A sweep study is finished when its ``headline.json`` is at least as new as the sweep's
    ``results.nc`` (within :data:`_CHECKOUT_S`), the last ``summary.json`` counts no failure, and every case of the spec
    (at ``size``) has its file in ``cases/``; a function study when its ``headline.json`` exists.
    """
    from .studies import Study

    headline = out / name / "headline.json"
    if not headline.exists():
        return False
    if not isinstance(study, Study):
        return True
    from .sweep import expand_cases, load_spec

    sweep = _sweep_dir(out, study)
    results, summary = sweep / "results.nc", _read_json(sweep / "summary.json")
    if not results.exists() or not isinstance(summary, dict) or summary.get("failed", 1) != 0:
        return False
    if headline.stat().st_mtime + _CHECKOUT_S < results.stat().st_mtime:  # the sweep changed after the analysis
        return False
    spec, root = load_spec(study.spec(size))
    return all((sweep / "cases" / f"{c.case_id}.nc").exists() for c in expand_cases(spec, root))


def _case_seconds(results_path: Path) -> float | None:
    """Sum of the cases' ``case_wall_s`` in ``results.nc`` (the study's compute cost), or None."""
    if not results_path.exists():
        return None
    try:
        import xarray as xr

        with xr.open_dataset(results_path, engine="h5netcdf") as ds:
            if "case_wall_s" not in ds:
                return None
            total = float(ds["case_wall_s"].sum(skipna=True))
    except Exception:
        return None
    return round(total, 3)


def _study_record(out: Path, name: str, study, state: str, **extra) -> dict:
    """The study's line of ``verdicts.json``: state, kind, folders, the sweep's counts."""
    from .studies import Study

    rec: dict[str, Any] = {"state": state, "kind": None, "folder": name, "sweep_folder": None, "error": None,
                           "wall_s": None, "cases": None, "computed": None, "resumed": None, "failed_cases": None,
                           "case_s_total": None, "figure": None, "headline": None}
    if study is not None:
        rec["kind"] = "sweep" if isinstance(study, Study) else "function"
    if isinstance(study, Study):
        sweep = _sweep_dir(out, study)
        rec["sweep_folder"] = sweep.name
        summary = _read_json(sweep / "summary.json")
        if isinstance(summary, dict):
            rec.update(wall_s=summary.get("wall_s"), cases=summary.get("cases"), computed=summary.get("computed"),
                       resumed=summary.get("resumed"), failed_cases=summary.get("failed"))
        rec["case_s_total"] = _case_seconds(sweep / "results.nc")
    if (out / name / "figure.png").exists():
        rec["figure"] = f"{name}/figure.png"
    if (out / name / "headline.json").exists():
        rec["headline"] = f"{name}/headline.json"
    rec.update({k: v for k, v in extra.items() if v is not None})
    return rec


def _mark_incomplete(out: Path, study, size: str, rec: dict) -> None:
    """A sweep study without a headline whose cases are partly on disk (a run interrupted, or
    committed part by part): state ``incomplete``, ``cases`` the spec's count and
    ``cases_committed`` how many of them have their file, so the report says how far it got."""
    from .studies import Study

    if not isinstance(study, Study):
        return
    try:
        from .sweep import expand_cases, load_spec

        spec, root = load_spec(study.spec(size))
        ids = [c.case_id for c in expand_cases(spec, root)]
    except Exception:  # a spec this version cannot expand: the record stays as it is
        return
    cases = _sweep_dir(out, study) / "cases"
    done = sum((cases / f"{i}.nc").exists() for i in ids)
    if 0 < done < len(ids):
        rec.update(state="incomplete", cases=len(ids), cases_committed=done, computed=None, resumed=None,
                   failed_cases=None, wall_s=None, error=f"{done} of {len(ids)} cases on disk")


def _partial_headline(out: Path, name: str, study, size: str, rec: dict) -> None:
    """The provisional headline of an ``incomplete`` study (:meth:`Study.partial` on the cases on
    disk, into ``OUT/NAME/NAME.partial.json`` and ``.png``): its claims are judged on it and
    marked provisional. An analysis that cannot work on the cases there leaves a note."""
    try:
        study.partial(out / name, size=size, sweep_dir=_sweep_dir(out, study))
    except ValueError as exc:
        rec["partial_error"] = str(exc)
        return
    rec["partial_headline"] = f"{name}/{name}.partial.json"
    if (out / name / f"{name}.partial.png").exists():
        rec["partial_figure"] = f"{name}/{name}.partial.png"


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


# --------------------------------------------------------------------------- running
class _SharedClient:
    """One dask client for every sweep of the reproduction, started at the first sweep that has
    cases to compute (a resumed reproduction starts no cluster)."""

    def __init__(self, stack: ExitStack, client, workers, scheduler, threads_per_case: int) -> None:
        self.stack, self.client, self.workers, self.scheduler = stack, client, workers, scheduler
        self.threads_per_case = threads_per_case

    def get(self):
        if self.client is None:
            from dask.distributed import Client, LocalCluster

            if self.scheduler:
                self.client = self.stack.enter_context(Client(self.scheduler))
            else:
                cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
                n = self.workers or max(1, cores // self.threads_per_case)
                cluster = self.stack.enter_context(LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR))
                self.client = self.stack.enter_context(Client(cluster))
        return self.client


def _max_threads(studies: dict, size: str) -> int:
    from .studies import Study
    from .sweep import load_spec

    threads = [1]
    for study in studies.values():
        if isinstance(study, Study):
            try:
                threads.append(load_spec(study.spec(size))[0].threads_per_case)
            except Exception:  # a broken spec fails when its study runs, with its own message
                pass
    return max(threads)


def _run_one(out: Path, name: str, study, size: str, shared: _SharedClient, cache: Path, emit: Callable) -> dict:
    """Run one study (resuming it); returns its record. Raises nothing: a failure is recorded."""
    from .studies import Study

    folder = out / name
    error_file = folder / "error.txt"
    t0 = time.perf_counter()
    try:
        if isinstance(study, Study):
            def forward(event: dict) -> None:
                emit(dict(event, study=name))

            sweep = _sweep_dir(out, study)
            # a sweep with nothing to compute needs no cluster: pass the client only when one is due
            client = shared.get() if _missing_cases(sweep, study, size) else None
            _, results = study.run(folder, size=size, client=client, cache=cache, progress=forward,
                                   sweep_dir=sweep if study.source else None)
            summary = json.loads(results.attrs.get("summary", "{}"))
            failed = int(summary.get("failed", 0))
            state, error = "done", None
            if failed:
                errors = [e for e in results["error"].values.ravel().tolist() if e]
                state = "failed"
                error = f"{failed} of {summary.get('cases')} cases failed (first: {errors[0] if errors else '?'})"
        else:
            table = study(folder, size=size, progress=lambda key, done, total: emit(
                {"event": "step", "study": name, "key": key, "done": done, "total": total}))
            write_json(folder / "headline.json", table)
            state, error = "done", None
    except Exception as exc:  # recorded; the reproduction goes on with the next study
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(error_file) as tmp:
            tmp.write_text(traceback.format_exc())
        return _study_record(out, name, study, "failed", error=_one_line(exc), run_s=round(time.perf_counter() - t0, 3),
                             error_file=f"{name}/error.txt")
    if error_file.exists():
        error_file.unlink()
    rec = _study_record(out, name, study, state, error=error, run_s=round(time.perf_counter() - t0, 3))
    if not isinstance(study, Study):
        rec["wall_s"] = rec["run_s"]
    return rec


def _missing_cases(sweep: Path, study, size: str) -> int:
    from .sweep import expand_cases, load_spec

    try:
        spec, root = load_spec(study.spec(size))
        return sum(not (sweep / "cases" / f"{c.case_id}.nc").exists() for c in expand_cases(spec, root))
    except Exception:
        return 1  # let the study's own run report the spec's error


# --------------------------------------------------------------------------- claims
def _import_studies() -> dict[str, str]:
    """Import every study module (registering its claims, goals, descriptions); a module that
    fails to import is returned (module -> one-line error) instead of hiding the others'."""
    import importlib

    from .studies import _catalogue

    broken = {}
    for module in sorted({m for m, _ in _catalogue().values()}):
        try:
            importlib.import_module(f"polypwfs.studies.{module}")
        except Exception as exc:
            broken[module] = _one_line(exc)
    return broken


def _claims() -> tuple[dict, dict[str, str]]:
    """The registered claims by id, and the study modules that do not import."""
    from .studies.claims import CLAIMS

    broken = _import_studies()
    return dict(CLAIMS), broken


def _jsonable(value):
    """Numbers as plain JSON (numpy scalars unwrapped, NaN/inf as None); nested containers too."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "shape", None) == ():
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def _claim_order(cid: str) -> tuple[int, str]:
    return (int(cid[1:]) if cid[1:].isdigit() else 10**6, cid)


def judge_all(out: Path, records: dict[str, dict], size: str = "full") -> dict[str, dict]:
    """Every claim's verdict (H1-H14 and any other registered one) from ``OUT/NAME/headline.json``."""
    from .studies.claims import Verdict, judge

    claims, broken = _claims()
    verdicts = {}
    for cid in sorted(set(CLAIM_TITLES) | set(claims), key=_claim_order):
        c = claims.get(cid)
        title, default_studies = CLAIM_TITLES.get(cid, (c.paper.split(".")[0] if c else cid, ()))
        studies = tuple(c.studies) if c else default_studies
        provisional: list[str] = []  # studies judged on their partial headline
        failed = {s: records[s]["error"] for s in studies if records.get(s, {}).get("state") == "failed"}
        raised = {s: e for s, e in failed.items() if not records[s].get("headline") or records[s].get("error_file")}
        if c is None:
            where = ", ".join(studies) or "?"
            v = Verdict("not run", notes=[f"no claim {cid} registered in this version (study {where})"])
            v.notes += [f"study module {m} does not import: {e}" for m, e in broken.items() if m in studies]
        elif raised:
            v = Verdict("error", notes=[f"study {s} failed: {e}" for s, e in raised.items()])
        else:
            headlines = {s: (_read_json(out / s / "headline.json") if records.get(s, {}).get("state") != "not run" else None)
                         for s in studies}
            provisional = [s for s in studies if headlines.get(s) is None and records.get(s, {}).get("partial_headline")]
            for s in provisional:
                headlines[s] = _read_json(out / records[s]["partial_headline"])
            v = judge(c, headlines)
            v.notes = list(v.notes) + [f"study {s}: {e}" for s, e in failed.items()]
            for s in studies:
                rec = records.get(s, {})
                if rec.get("state") != "incomplete":
                    continue
                done = (headlines.get(s) or {}).get("partial", {}).get("done") if s in provisional else None
                v.notes.append(
                    (f"provisional: judged on the {done} finished of {rec['cases']} cases of {s} ({s}.partial.json); "
                     if s in provisional else f"study {s} is incomplete: {rec['cases_committed']} of {rec['cases']} cases on disk; ")
                    + f"`polypwfs reproduce --out DIR --size {size} --only {s}` resumes it")
                if rec.get("partial_error"):
                    v.notes.append(rec["partial_error"])
        verdicts[cid] = {
            "title": title, "paper": c.paper if c else "", "studies": list(studies),
            "thresholds": c.thresholds if c else "", **_jsonable(v.to_dict()),
            "provisional": bool(c is not None and not raised and provisional),
        }
    return verdicts


def _goals() -> tuple[dict, dict]:
    """The registered descriptions of the studies beyond the paper and their goals by id."""
    from .studies.goals import BEYOND_STUDIES, GOALS

    _import_studies()
    return dict(BEYOND_STUDIES), dict(GOALS)


def judge_beyond(out: Path, records: dict[str, dict], names: tuple[str, ...] | None = None) -> dict[str, dict]:
    """Each study beyond the paper: its title, what issue #10 asks, its headline as rows (label,
    value, unit), its goals' verdicts (``met`` / ``not met`` / ``not run`` / ``error``) and one
    ``status`` for the study (``no goal`` when the issue sets none)."""
    from .studies.goals import judge_goal, overall_status

    described, goals = _goals()
    result = {}
    for name in (BEYOND if names is None else names):
        rec = records.get(name, {})
        d = described.get(name)
        headline = _read_json(out / name / "headline.json") if rec.get("state") != "not run" else None
        raised = rec.get("state") == "failed" and (not rec.get("headline") or rec.get("error_file"))
        rows, notes = [], []
        if headline is not None and d is not None:
            try:
                rows = [[str(label), value, str(unit)] for label, value, unit in d.rows(headline)]
            except Exception as exc:  # a headline of another version: the goals are still judged
                notes.append(f"headline table: {_one_line(exc)} (see headline.json)")
        verdicts = {}
        for gid, g in goals.items():
            if g.study != name:
                continue
            if raised:
                from .studies.claims import Verdict

                v = Verdict("error", notes=[f"study {name} failed: {rec.get('error')}"])
            else:
                v = judge_goal(g, headline)
            verdicts[gid] = {"text": g.text, "source": g.source, "rule": g.rule, **_jsonable(v.to_dict())}
        status = overall_status([v["status"] for v in verdicts.values()])
        if status is None:
            status = "no goal" if headline is not None else ("error" if raised else "not run")
        result[name] = {"title": d.title if d else name, "issue": d.issue if d else "", "status": status,
                        "rows": _jsonable(rows), "notes": notes, "goals": verdicts}
    return result


# --------------------------------------------------------------------------- provenance
def _git_commit(here: Path | None = None) -> str | None:
    """The package's git commit (``abc1234``), None outside a clone.

    ``+dirty`` is appended when the package's own source (the tracked files under ``here``,
    by default this package's folder) differs from that commit. Changes elsewhere in the
    clone, such as the result files a reproduction writes under ``docs/results``, do not
    count: they are outputs, not the code that made them.
    """
    here = Path(__file__).resolve().parent if here is None else Path(here)
    try:
        sha = subprocess.run(["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True,
                             timeout=10)
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no", "--", "."],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return sha.stdout.strip() + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


# --------------------------------------------------------------------------- the driver
def reproduce(
    out: str | Path,
    size: str = "full",
    client=None,
    workers: int | None = None,
    scheduler: str | None = None,
    only=None,
    progress: Callable[[dict], None] | None = None,
    cache: str | Path | None = None,
    paper_only: bool = False,
) -> dict:
    """Run the paper's studies and those beyond it, judge H1-H14 and the goals, write
    ``OUT/verdicts.json`` and ``OUT/index.html``.

    Parameters
    ----------
    out : folder of the reproduction; ``OUT/NAME/`` per study (``cases/``, ``results.nc``,
        ``summary.json``, ``figure.png``, ``headline.json``), ``OUT/cache/`` (built systems and
        OG tables shared by all sweeps; not results), ``OUT/verdicts.json``, ``OUT/index.html``.
    size : ``"full"`` (the paper's systems) or ``"ci"`` (the same protocols on small systems).
    client : dask.distributed.Client, optional
        Run every sweep on it. Otherwise ``scheduler`` (``tcp://HOST:8786``) or one
        ``LocalCluster`` of ``workers`` processes (default one per core), started once, at the
        first sweep with cases to compute.
    only : names (or ``"a,b"``) of the studies to run this time (of :data:`ORDER` and
        :data:`BEYOND`); the others are not run, but their existing headlines are still judged,
        so the report stays complete.
    progress : callable, optional
        Called with event mappings: ``{"event": "study", "name", "index", "total", "state":
        "start" | "done" | "resumed" | "failed" | "not run" | "skipped", "error"}``; the sweep
        engine's events (``start``, ``case``, ``warning``) with ``"study"`` added; a function
        study's steps ``{"event": "step", "study", "key", "done", "total"}``.
    cache : folder shared by the sweeps (default ``OUT/cache``; on a cluster, on a file system
        every worker sees).
    paper_only : bool
        Do not run the studies beyond the paper (:data:`BEYOND`, after the paper's at the same
        ``size``); their existing headlines are still shown and judged.

    Returns
    -------
    dict
        The content of ``verdicts.json``: ``claims`` (id -> title, paper, studies, thresholds,
        status, numbers, notes), ``beyond`` (study -> title, issue, status, rows, notes, goals:
        id -> text, source, rule, status, numbers, notes), ``studies`` (name -> state, error,
        wall time, case counts, files; the paper's then those beyond it; a sweep study not run
        this time whose cases are only partly on disk is ``incomplete``, with ``cases`` and
        ``cases_committed``, and its claims say so in their notes), ``size``,
        ``version``, ``commit``, ``created``, ``wall_s``, ``failed`` (the studies that failed).

    Raises
    ------
    ValueError
        One line naming the argument (``size``, ``workers``, ``only``) and the allowed values.
    """
    from . import __version__
    from .studies import get_study, list_studies

    t_start = time.perf_counter()
    _check_args(size, workers, scheduler, client)
    selected = check_only(only, paper_only)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_size_marker(out, size)
    cache_dir = Path(cache) if cache is not None else out / "cache"
    emit = progress or (lambda event: None)

    available = list_studies()
    studies: dict[str, Any] = {}
    records: dict[str, dict] = {}
    run_order = ORDER + BEYOND
    for name in run_order:
        if name not in available:
            records[name] = _study_record(out, name, None, "not run", error="not in this version of the package")
            continue
        try:
            studies[name] = get_study(name)
        except Exception as exc:  # its module does not import
            records[name] = _study_record(out, name, None, "failed", error=_one_line(exc))

    with ExitStack() as stack:
        shared = _SharedClient(stack, client, workers, scheduler, _max_threads(studies, size))
        for index, name in enumerate(run_order, 1):
            base = {"event": "study", "name": name, "index": index, "total": len(run_order)}
            if name in records:  # not in the package, or its module is broken
                emit(dict(base, state=records[name]["state"], error=records[name]["error"]))
                continue
            study = studies[name]
            if (selected is not None and name not in selected) or (paper_only and name in BEYOND):
                records[name] = _study_record(out, name, study, "skipped")
                emit(dict(base, state="skipped", error=None))
                continue
            if study_finished(out, name, study, size):
                records[name] = _study_record(out, name, study, "resumed")
                emit(dict(base, state="resumed", error=None))
                continue
            emit(dict(base, state="start", error=None))
            records[name] = _run_one(out, name, study, size, shared, cache_dir, emit)
            emit(dict(base, state=records[name]["state"], error=records[name]["error"],
                      wall_s=records[name].get("run_s")))

    records = {name: records[name] for name in run_order}  # the report lists them in run order
    for name, rec in records.items():
        if name in studies and rec["state"] == "skipped" and not rec.get("headline"):
            _mark_incomplete(out, studies[name], size, rec)
            if rec["state"] == "incomplete":
                _partial_headline(out, name, studies[name], size, rec)
    doc = {
        "size": size, "version": __version__, "commit": _git_commit(), "created": _now(),
        "wall_s": round(time.perf_counter() - t_start, 3),
        "failed": [n for n in run_order if records[n]["state"] == "failed"],
        "studies": records, "claims": judge_all(out, records, size), "beyond": judge_beyond(out, records),
    }
    doc = _jsonable(doc)
    write_json(out / "verdicts.json", doc)
    with atomic_path(out / "index.html") as tmp:
        tmp.write_text(render_html(doc, out), encoding="utf-8")
    return doc


# --------------------------------------------------------------------------- the report
_CSS = """
:root{--fg:#1f2328;--muted:#59636e;--line:#d1d9e0;--soft:#f6f8fa}
*{box-sizing:border-box}
body{font:15px/1.5 -apple-system,"Segoe UI",Helvetica,Arial,sans-serif;color:var(--fg);margin:0;background:#fff}
main{max-width:1320px;margin:0 auto;padding:28px 32px 60px}
h1{font-size:26px;margin:0 0 4px}
h2{font-size:20px;margin:40px 0 12px;padding-bottom:6px;border-bottom:1px solid var(--line)}
p.meta{color:var(--muted);margin:0 0 18px;font-size:13.5px}
p.meta code{background:var(--soft);padding:1px 5px;border-radius:4px}
.counts{display:flex;gap:10px;flex-wrap:wrap;margin:10px 0 22px}
.count{border:1px solid var(--line);border-radius:8px;padding:8px 14px;min-width:120px;background:var(--soft)}
.count b{display:block;font-size:22px;line-height:1.2}
.count span{font-size:12.5px;color:var(--muted)}
table{border-collapse:collapse;width:100%;font-size:13.5px}
th,td{border-bottom:1px solid var(--line);padding:6px 10px;text-align:left;vertical-align:top}
th{background:var(--soft);font-weight:600;white-space:nowrap}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
tr:hover td{background:#fafbfc}
a{color:#0969da;text-decoration:none}a:hover{text-decoration:underline}
.badge{display:inline-block;color:#fff;border-radius:999px;padding:1px 11px;font-size:12.5px;font-weight:600;
white-space:nowrap;letter-spacing:.2px}
.claim{border:1px solid var(--line);border-radius:10px;margin:22px 0;overflow:hidden}
.claim>header{display:flex;align-items:center;gap:14px;padding:12px 18px;background:var(--soft);
border-bottom:1px solid var(--line)}
.claim>header h3{margin:0;font-size:17px;flex:1}
.claim>header .id{font-weight:700;margin-right:6px}
.body{display:grid;grid-template-columns:minmax(0,5fr) minmax(0,6fr);gap:22px;padding:16px 18px}
.body.nofig{grid-template-columns:minmax(0,1fr)}
.label{font-size:11.5px;text-transform:uppercase;letter-spacing:.6px;color:var(--muted);margin:14px 0 4px;font-weight:600}
.label:first-child{margin-top:0}
blockquote{margin:0;padding:6px 12px;border-left:3px solid #8c959f;color:#32383f;background:#fbfbfc}
.verdict{display:flex;gap:12px;align-items:flex-start;background:#fff8e6;border:1px solid #f0dca8;border-radius:6px;
padding:8px 10px}
.verdict .badge{margin-top:1px}
.thresholds{font-size:13px;color:#32383f}
table.numbers{width:auto;min-width:340px;max-width:100%}
table.numbers th:last-child{text-align:right}
table.numbers td:first-child{font-family:ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;font-size:12.5px}
td.links a{white-space:nowrap}
.err{display:block;font-size:12px;color:#8a1c1c;margin-top:2px;max-width:260px}.err.quiet{color:var(--muted)}
ul.notes{margin:0;padding-left:18px;font-size:13px;color:#32383f}
.links a{margin-right:12px;font-size:13.5px}
td.links{font-size:13px}td.links a{margin-right:9px}
figure{margin:0}
figure img{width:100%;height:auto;border:1px solid var(--line);border-radius:6px;background:#fff}
figcaption{font-size:12.5px;color:var(--muted);margin-top:4px}
.empty{color:var(--muted);font-style:italic;font-size:13.5px}
.state-failed{color:#c62828;font-weight:600}.state-done,.state-resumed{color:#1a7f37}
.state-not-run,.state-skipped{color:#6b7280}.state-incomplete{color:#b35900;font-weight:600}
.provisional{display:inline-block;margin-left:6px;padding:1px 7px;border:1px dashed #b35900;border-radius:10px;color:#b35900;font-size:12px}
footer{margin-top:40px;color:var(--muted);font-size:12.5px}
tr.sub td{background:var(--soft);font-weight:600;color:var(--muted);font-size:12.5px;letter-spacing:.3px}
.goal{margin:0 0 8px}.goal .text{font-weight:600}.goal .source{color:var(--muted);font-size:12px}
table.numbers.rows{width:100%}table.numbers.rows td:first-child{font-family:inherit;font-size:13px}
table.numbers.rows th:nth-child(2){text-align:right}table.numbers.rows th:last-child{text-align:left}
table.numbers td.unit{color:var(--muted);white-space:nowrap}
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _href(rel: str) -> str:
    return quote(rel, safe="/")


def _badge(status: str) -> str:
    colour = _BADGE.get(status) or _GOAL_BADGE.get(status, "#6b7280")
    return f'<span class="badge" style="background:{colour}">{_e(status)}</span>'


def _fmt(value) -> str:
    if isinstance(value, bool) or value is None:
        return "—" if value is None else str(value).lower()
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}" if value != 0 else "0"
    if isinstance(value, (list, tuple)):
        return ", ".join(_fmt(v) for v in value)
    return str(value)


def _duration(seconds) -> str:
    if seconds is None:
        return "—"
    seconds = float(seconds)
    if seconds < 60:
        return f"{seconds:.1f} s"
    if seconds < 3600:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def _links(out: Path, rec: dict | None) -> str:
    if not rec:
        return ""
    items = []
    name, sweep = rec["folder"], rec.get("sweep_folder")
    if sweep and (out / sweep / "results.nc").exists():
        items.append((f"{sweep}/results.nc", "results.nc"))
    if rec.get("headline"):
        items.append((rec["headline"], "headline.json"))
    if rec.get("partial_headline"):
        items.append((rec["partial_headline"], rec["partial_headline"].rsplit("/", 1)[-1]))
    if sweep and (out / sweep / "cases").is_dir():
        items.append((f"{sweep}/cases/", "cases/"))
    if sweep and (out / sweep / "summary.json").exists():
        items.append((f"{sweep}/summary.json", "summary.json"))
    if rec.get("error_file"):
        items.append((rec["error_file"], "error.txt"))
    if (out / name).is_dir():
        items.append((f"{name}/", "folder"))
    return " ".join(f'<a href="{_href(h)}">{_e(t)}</a>' for h, t in items)


def _notes_and_data(notes: list[str], names: list[str], studies: dict, out: Path) -> list[str]:
    """The notes (if any) and the data links of the named studies, for a card."""
    parts = []
    if notes:
        parts.append('<div class="label">Notes</div>')
        parts.append('<ul class="notes">' + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>")
    parts.append('<div class="label">Data</div>')
    links = [f"<div class='links'><b>{_e(s)}</b> ({_e(studies.get(s, {}).get('state', 'not run'))}): "
             f"{_links(out, studies.get(s)) or '<span class=empty>no files yet</span>'}</div>" for s in names]
    parts.append("".join(links) or '<div class="empty">no study</div>')
    return parts


def _provisional_tag(v: dict) -> str:
    return " <span class='provisional'>provisional</span>" if v.get("provisional") else ""


def _claim_section(cid: str, v: dict, doc: dict, out: Path) -> str:
    studies = doc["studies"]
    figures = [(s, studies[s].get("figure") or studies[s].get("partial_figure")) for s in v["studies"]
               if studies.get(s, {}).get("figure") or studies.get(s, {}).get("partial_figure")]
    left = ['<div class="label">The paper</div>']
    left.append(f"<blockquote>{_e(v['paper'] or v['title'])}</blockquote>")
    left.append('<div class="label">Verdict, computed from our numbers, and its rule</div>')
    rule = _e(v["thresholds"]) if v["thresholds"] else "<i>no rule registered yet</i>"
    left.append(f'<div class="verdict">{_badge(v["status"])}{_provisional_tag(v)}<div class="thresholds">{rule}</div></div>')
    left.append('<div class="label">Our numbers</div>')
    if v["numbers"]:
        rows = "".join(f'<tr><td>{_e(k)}</td><td class="num">{_e(_fmt(x))}</td></tr>' for k, x in v["numbers"].items())
        left.append(f"<table class='numbers'><tr><th>quantity</th><th>value</th></tr>{rows}</table>")
    else:
        left.append('<div class="empty">none</div>')
    left.extend(_notes_and_data(v["notes"], v["studies"], studies, out))
    right = "".join(_figure(s, f) for s, f in figures)
    cls = "body" if figures else "body nofig"
    return (f'<section class="claim" id="{_e(cid)}"><header><h3><span class="id">{_e(cid)}</span>{_e(v["title"])}</h3>'
            f'{_badge(v["status"])}{_provisional_tag(v)}</header><div class="{cls}"><div>{"".join(left)}</div>'
            + (f"<div>{right}</div>" if figures else "") + "</div></section>")


def _figure(name: str, rel: str) -> str:
    return (f'<figure><a href="{_href(rel)}"><img src="{_href(rel)}" alt="figure of {_e(name)}" loading="lazy"></a>'
            f"<figcaption>{_e(name)}: <code>{_e(rel)}</code></figcaption></figure>")


def _beyond_section(name: str, b: dict, doc: dict, out: Path) -> str:
    """The card of one study beyond the paper: what issue #10 asks, its goals judged, its
    numbers (label, value, unit), its data and figure."""
    rec = doc["studies"].get(name, {})
    left = ['<div class="label">What issue #10 asks</div>', f"<blockquote>{_e(b['issue'] or b['title'])}</blockquote>"]
    left.append('<div class="label">Goals, judged from our numbers</div>')
    if b["goals"]:
        for gid, g in b["goals"].items():
            numbers = "; ".join(f"{k} = {_fmt(x)}" for k, x in g["numbers"].items())
            notes = "".join(f"<br><span class='source'>{_e(n)}</span>" for n in g["notes"])
            left.append(f'<div class="verdict goal" id="{_e(gid)}">{_badge(g["status"])}<div class="thresholds">'
                        f'<span class="text">{_e(g["text"])}</span> <span class="source">· {_e(g["source"])}</span><br>'
                        f'{_e(g["rule"])}' + (f"<br><span class='source'>{_e(numbers)}</span>" if numbers else "")
                        + f"{notes}</div></div>")
    else:
        left.append('<div class="empty">issue #10 sets this study no goal: a measurement, shown by its numbers</div>')
    left.append('<div class="label">Our numbers</div>')
    if b["rows"]:
        rows = "".join(f'<tr><td>{_e(label)}</td><td class="num">{_e(_fmt(value))}</td><td class="unit">{_e(unit)}</td></tr>'
                       for label, value, unit in b["rows"])
        left.append(f"<table class='numbers rows'><tr><th>quantity</th><th>value</th><th>unit</th></tr>{rows}</table>")
    else:
        left.append('<div class="empty">none yet</div>')
    left.extend(_notes_and_data(b["notes"], [name], doc["studies"], out))
    fig = rec.get("figure")
    cls = "body" if fig else "body nofig"
    return (f'<section class="claim beyond" id="{_e(name)}"><header><h3><span class="id">{_e(name)}</span>'
            f'{_e(b["title"])}</h3>{_badge(b["status"])}</header><div class="{cls}"><div>{"".join(left)}</div>'
            + (f"<div>{_figure(name, fig)}</div>" if fig else "") + "</div></section>")


def _beyond_part(doc: dict, out: Path) -> list[str]:
    beyond = doc.get("beyond") or {}
    if not beyond:
        return []
    goals = [g["status"] for b in beyond.values() for g in b["goals"].values()]
    counts = {s: goals.count(s) for s in ("met", "not met", "not run", "error")}
    parts = [
        "<h2 id='beyond'>Beyond the paper</h2>",
        "<p class='meta'>Studies of what only a polychromatic sensor can measure, and of its chromatic problems "
        "(issue #10; the paper's Secs. 2 and 7 name them, it does not quantify them). They test no claim of the "
        "paper; where the issue sets a goal, it is judged by code from the study's <code>headline.json</code> "
        f"against the rule shown beside it (<code>polypwfs.studies.goals</code>). Same size as above "
        f"(<code>{_e(doc['size'])}</code>).</p>",
        "<div class='counts'>" + "".join(
            f"<div class='count'><b style='color:{_GOAL_BADGE[s]}'>{n}</b><span>goals {_e(s)}</span></div>"
            for s, n in counts.items()) + "</div>",
        "<table><tr><th>study</th><th>what it shows</th><th>goals</th><th>verdict</th></tr>",
    ]
    for name, b in beyond.items():
        goal_links = " ".join(f"<a href='#{_e(gid)}'>{_e(gid.split('/', 1)[1])}</a>&nbsp;{_badge(g['status'])}"
                              for gid, g in b["goals"].items()) or "<span class='empty'>no goal</span>"
        parts.append(f"<tr><td><a href='#{_e(name)}'><b>{_e(name)}</b></a></td><td>{_e(b['title'])}</td>"
                     f"<td>{goal_links}</td><td>{_badge(b['status'])}</td></tr>")
    parts.append("</table>")
    parts.extend(_beyond_section(name, b, doc, out) for name, b in beyond.items())
    return parts


def render_html(doc: dict, out: str | Path) -> str:
    """The self-contained report (inline CSS, no script) of a ``verdicts.json`` document;
    figures and data are linked by paths relative to ``out``."""
    out = Path(out)
    claims, studies = doc["claims"], doc["studies"]
    counts = {s: sum(v["status"] == s for v in claims.values()) for s in _BADGE}
    commit = doc.get("commit") or "unknown"
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>polypwfs — reproduction of the paper ({_e(doc['size'])})</title><style>{_CSS}</style></head><body><main>",
        "<h1>Reproduction of the paper's headline results</h1>",
        f"<p class='meta'>Magniez et al., <i>Polychromatic pyramid wavefront sensor with MKID technology</i> · "
        f"size <code>{_e(doc['size'])}</code> · polypwfs <code>{_e(doc['version'])}</code> · commit "
        f"<code>{_e(commit)}</code> · {_e(doc['created'])} · this call {_e(_duration(doc['wall_s']))} · "
        f"<a href='verdicts.json'>verdicts.json</a></p>",
        "<div class='counts'>" + "".join(
            f"<div class='count'><b style='color:{c}'>{counts[s]}</b><span>{_e(s)}</span></div>" for s, c in _BADGE.items())
        + "</div>",
        *([f"<p class='meta'><span class='provisional'>provisional</span> "
           f"{', '.join(_e(c) for c, v in claims.items() if v.get('provisional'))}: judged on the finished cases "
           "of a study that is not complete yet (its claim's notes say how many, and how to resume it).</p>"]
          if any(v.get("provisional") for v in claims.values()) else []),
        *([f"<p class='meta'>After the claims: <a href='#beyond'>beyond the paper</a>, {len(doc['beyond'])} studies "
           "of issue #10 and their goals (met / not met).</p>"] if doc.get("beyond") else []),
        "<h2>Summary</h2><table><tr><th>id</th><th>claim</th><th>studies</th><th>verdict</th></tr>",
    ]
    for cid, v in claims.items():
        parts.append(f"<tr><td><a href='#{_e(cid)}'><b>{_e(cid)}</b></a></td><td>{_e(v['title'])}</td>"
                     f"<td>{_e(', '.join(v['studies']))}</td><td>{_badge(v['status'])}{_provisional_tag(v)}</td></tr>")
    parts.append("</table>")
    parts.append("<h2>Studies</h2><table><tr><th>#</th><th>study</th><th>state</th><th>cases</th><th>computed</th>"
                 "<th>resumed</th><th>failed</th><th>wall, last call</th><th>Σ case time</th><th>data</th></tr>")
    beyond_names = set(doc.get("beyond") or ())
    for i, (name, rec) in enumerate(studies.items(), 1):
        if name in beyond_names and i > 1 and list(studies)[i - 2] not in beyond_names:
            parts.append("<tr class='sub'><td colspan='10'>beyond the paper (issue #10): function studies, "
                         "run in the driver after the paper's</td></tr>")
        state = rec["state"]
        err = (f"<span class='err{'' if state == 'failed' else ' quiet'}'>{_e(rec['error'])}</span>"
               if rec.get("error") else "")
        cells = "".join(f"<td class='num'>{_e(_fmt(rec.get(k)))}</td>" for k in ("cases", "computed", "resumed", "failed_cases"))
        parts.append(f"<tr><td class='num'>{i}</td><td><b>{_e(name)}</b></td>"
                     f"<td><span class='state-{_e(state.replace(' ', '-'))}'>{_e(state)}</span>{err}</td>{cells}"
                     f"<td class='num'>{_e(_duration(rec.get('wall_s')))}</td><td class='num'>{_e(_duration(rec.get('case_s_total')))}</td>"
                     f"<td class='links'>{_links(out, rec)}</td></tr>")
    parts.append("</table><h2>Claims</h2>")
    parts.extend(_claim_section(cid, v, doc, out) for cid, v in claims.items())
    parts.extend(_beyond_part(doc, out))
    parts.append("<footer>Verdicts are computed by code (<code>polypwfs.studies.claims</code>, "
                 "<code>polypwfs.studies.goals</code>) from each study's "
                 "<code>headline.json</code> against the rule shown next to it; <code>polypwfs reproduce --out DIR "
                 f"--size {_e(doc['size'])}</code> regenerates this page and resumes unfinished studies. "
                 "See docs/reproduce.md.</footer></main></body></html>")
    return "\n".join(parts)
