"""Studies: one per figure or table of the paper, each a sweep spec plus its analysis.

A study ships its spec as ``specs/NAME.yaml`` (the paper's system) and ``specs/NAME.ci.yaml``
(the same protocol on the small ``demo`` system, which the test suite runs in seconds), and an
``analyse(results) -> dict`` turning the sweep's ``results.nc`` into the study's table. The
sweep engine gives every study scale-out (``--workers``, ``--scheduler``), calibration reuse
and resume for free.

Run from the command line: ``polypwfs study NAME --out DIR [--size ci|full] [--workers N |
--scheduler ADDRESS]``.
"""

from __future__ import annotations

import ast
import importlib
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable

import yaml

__all__ = ["Study", "STUDIES", "register", "get_study", "list_studies", "IDEAL_NOISE_FREE"]

IDEAL_NOISE_FREE = {"source.magnitude": None, "detector.kind": "ideal", "pyramid.wavelengths_per_band": 1}
"""Overrides taking the ``demo`` preset (photon noise through the MEC MKID; H, wider than 15% of
its centre, sampled at 3 wavelengths) back to a noise-free ideal photon counter with one
wavelength per band: the system of the studies beyond the paper that start from the demo optics
(``ncpa``, ``star_colour``, ``segment_phasing``, ``pupil_dispersion``; ``adc_feedback`` keeps its
own photon noise), and the one their committed results were computed on."""

STUDIES: dict[str, Callable] = {}
"""Function studies registered with :func:`register` (filled as their modules are imported)."""


def register(name: str):
    """Decorator adding a function study ``fn(out, *, size="full", progress=None) -> dict`` (one
    that is not a sweep: it runs in the calling process, resumable through its own files)."""

    def deco(fn: Callable) -> Callable:
        STUDIES[name] = fn
        return fn

    return deco


@dataclass(frozen=True)
class Study:
    """A shipped sweep spec, the analysis of its results, and its figure.

    ``analyse(results) -> dict`` gives the study's table, written as ``headline.json``;
    ``plot(results) -> matplotlib Figure`` (optional) draws ``figure.png``, like the paper's
    figure (same axes, units and legend). ``source`` names another study whose sweep this one
    analyses (``residual_psd`` reads the runs of ``limiting_magnitude``): its spec is used, and
    the sweep runs in ``sweep_dir`` (the reproduction report passes the source study's folder,
    so the runs are shared).
    """

    name: str
    analyse: Callable
    plot: Callable | None = None
    source: str | None = None

    def spec(self, size: str = "full") -> dict:
        """The study's spec as a mapping (``size``: ``"full"`` or ``"ci"``)."""
        suffix = ".yaml" if size == "full" else ".ci.yaml"
        name = self.source or self.name
        text = (resources.files("polypwfs.studies") / "specs" / f"{name}{suffix}").read_text()
        return yaml.safe_load(text)

    def run(self, out: str | Path, *, size: str = "full", client=None, workers=None, scheduler=None, cache=None,
            progress=None, sweep_dir: str | Path | None = None):
        """Run the sweep (into ``sweep_dir``, default ``out``), analyse it, write ``headline.json``
        and ``figure.png`` into ``out``; returns ``(table, results)``. Cases already in the
        sweep folder are not recomputed."""
        from ..io import atomic_path, write_json
        from ..sweep import run_sweep

        out = Path(out)
        results = run_sweep(self.spec(size), sweep_dir or out, client, workers=workers, scheduler=scheduler, cache=cache,
                            progress=progress)
        table = self.analyse(results)
        out.mkdir(parents=True, exist_ok=True)
        if self.plot is not None:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            fig = self.plot(results)
            with atomic_path(out / "figure.png") as tmp:
                fig.savefig(tmp, dpi=110, format="png")
            plt.close(fig)
        write_json(out / "headline.json", table)  # last: its presence marks a finished study
        return table, results

    def partial(self, out: str | Path, *, size: str = "full", sweep_dir: str | Path | None = None):
        """Analyse the cases already on disk without running any (a long study half-way).

        The cases of the spec found in ``sweep_dir`` (default ``out``) ``/cases`` are assembled
        as :func:`~polypwfs.sweep.engine.assemble_results` does (missing ones NaN, status 1)
        and analysed; the table, with ``"partial": {"cases": N, "done": n}`` first, is written
        to ``out/NAME.partial.json`` and the figure to ``out/NAME.partial.png``, never to
        ``headline.json`` (whose presence marks a finished study). Returns ``(table, results)``.

        Raises ValueError (one line) when no case of the spec is on disk, or when the analysis
        cannot work on the cases there.
        """
        from ..io import atomic_path, write_json
        from ..sweep import expand_cases, load_spec
        from ..sweep.engine import assemble_results

        out, sweep = Path(out), Path(sweep_dir or out)
        spec, root = load_spec(self.spec(size))
        cases = expand_cases(spec, root)
        results = assemble_results(spec, cases, sweep)
        done = int((results["status"] == 0).sum())
        if done == 0:
            raise ValueError(f"--partial: no finished case of {spec.name} ({size} size) in {sweep / 'cases'}")
        from ..reproduce import _jsonable

        what = f"{self.name} cannot be analysed on {done} of {len(cases)} cases"
        try:
            # strict JSON: the panels without a finished case hold NaN, written as null
            table = _jsonable({"partial": {"cases": len(cases), "done": done}, **self.analyse(results)})
        except Exception as exc:  # an analysis written for the whole grid: one line, never a traceback
            raise ValueError(f"--partial: {what} ({type(exc).__name__}: {exc})") from None
        out.mkdir(parents=True, exist_ok=True)
        if self.plot is not None:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            try:
                fig = self.plot(results)
            except Exception as exc:
                raise ValueError(f"--partial: {self.name}'s figure cannot be drawn on {done} of {len(cases)} cases "
                                 f"({type(exc).__name__}: {exc})") from None
            fig.text(0.005, 0.005, f"partial: {done} of {len(cases)} cases", fontsize=8, color="#b35900",
                     ha="left", va="bottom")
            with atomic_path(out / f"{self.name}.partial.png") as tmp:
                fig.savefig(tmp, dpi=110, format="png")
            plt.close(fig)
        write_json(out / f"{self.name}.partial.json", table)
        return table, results

    def __call__(self, out: str | Path, *, size: str = "full", **kwargs) -> dict:
        """Run and return the study's table."""
        return self.run(out, size=size, **kwargs)[0]


_SOURCE = re.compile(r"""^SOURCE\s*=\s*["'][\w-]+["']""", re.M)
_REGISTER = re.compile(r"""^@register\(\s*["']([\w-]+)["']\s*\)""", re.M)


def _catalogue() -> dict[str, tuple[str, str]]:
    """Study name -> (module, one-line description), read from the sources without importing
    them: sweep studies are the ``specs/NAME.yaml`` files (module ``NAME``), function studies
    the ``@register("NAME")`` decorators."""
    folder = resources.files("polypwfs.studies")
    found: dict[str, tuple[str, str]] = {}
    modules = {f.name[:-3]: f.read_text() for f in folder.iterdir() if f.name.endswith(".py") and not f.name.startswith("_")}
    for f in (folder / "specs").iterdir():
        name = f.name.removesuffix(".yaml")
        if f.name.endswith(".yaml") and not name.endswith(".ci") and name in modules:
            found[name] = (name, "sweep")
    for module, text in modules.items():
        if _SOURCE.search(text):  # analyses another study's sweep (``SOURCE = "name"``)
            found[module] = (module, "sweep")
        for name in _REGISTER.findall(text):
            found.setdefault(name, (module, "function"))
    out = {}
    for name, (module, kind) in sorted(found.items()):
        doc = (ast.get_docstring(ast.parse(modules[module])) or "").strip().splitlines()
        out[name] = (module, doc[0].rstrip(".") if doc else kind)
    return out


def list_studies() -> dict[str, str]:
    """Every study and its one-line description."""
    return {name: doc for name, (_, doc) in _catalogue().items()}


def get_study(name: str) -> Study | Callable:
    """A study by name: a :class:`Study` (sweep spec + analysis) or a registered function."""
    catalogue = _catalogue()
    if name not in catalogue:
        raise ValueError(f"study: unknown study {name!r} (available: {', '.join(sorted(catalogue))})")
    module = importlib.import_module(f"{__name__}.{catalogue[name][0]}")
    if name in STUDIES:
        return STUDIES[name]
    return Study(name, module.analyse, getattr(module, "plot", None), getattr(module, "SOURCE", None))
