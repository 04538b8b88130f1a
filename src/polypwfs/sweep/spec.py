"""Sweep specifications: a validated YAML grid of closed-loop cases.

A spec names a base configuration (preset or config file), overrides applied to every case,
the axes varied (``grid``: cartesian product; ``zip``: varied together), the number of
independent realisations, what runs inside each case (``hooks``) and what is saved. It expands
into :class:`Case` objects, each with a validated :class:`~polypwfs.config.SystemConfig`, a
content-addressed id and a seed derived from the spec's seed and the case's coordinates.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..config import LATER_FIELDS, ConfigError, SystemConfig, list_presets, load_config, load_preset

__all__ = ["SpecError", "HooksSpec", "SweepSpec", "Case", "load_spec", "expand_cases", "axis_dim", "ENGINE_VERSION"]

ENGINE_VERSION = 1
"""Bumped when a case's result for the same configuration would change (part of the case id)."""

HOOK_FIELDS = {"og_tracking": "optical_gain.tracking", "og_compensation": "optical_gain.compensation"}
"""``hooks:`` names and the configuration fields they set in every case."""

TASK_PREFIX = "task."
"""Axes starting with this are parameters of the case's task, not configuration fields."""


class SpecError(ValueError):
    """Invalid sweep spec; the one-line message names the key."""


class HooksSpec(BaseModel):
    """What runs inside each case.

    ``og_tracking`` / ``og_compensation`` set ``optical_gain.tracking`` / ``compensation`` of
    every case (the tracker is attached exactly as :func:`polypwfs.simulation.demo.tracked_runs`
    does it); left unset, the base configuration decides. ``step`` names a factory
    ``"package.module:function"`` called as ``factory(system, coordinates)`` on the worker, which
    returns an extra per-frame step hook (or None).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    og_tracking: bool | None = None
    og_compensation: bool | None = None
    step: str | None = None

    @field_validator("step")
    @classmethod
    def _check_step(cls, value: str | None) -> str | None:
        if value is not None and (value.count(":") != 1 or not all(value.split(":"))):
            raise ValueError(f"hooks.step: must be 'package.module:function' (got {value!r})")
        return value


class SweepSpec(BaseModel):
    """A parameter sweep (see ``docs/sweeps.md`` for every key)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "sweep"
    base: str = "demo"
    set: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    zip: dict[str, list[Any]] = Field(default_factory=dict)
    repeats: int = Field(1, ge=1, le=100000)
    seed: int | None = Field(None, ge=0)
    same_turbulence: list[str] = Field(default_factory=list)
    hooks: HooksSpec = HooksSpec()
    save: list[Literal["summary", "psd", "psf", "telemetry", "og"]] = Field(default_factory=lambda: ["summary"])  # type: ignore[arg-type]  # mypy infers list[str] for the lambda
    task: str = "loop"
    threads_per_case: int = Field(1, ge=1, le=64)
    fft_backend: str | None = None
    pyramid_kernel: Literal["numpy", "numba"] = "numpy"
    retries: int = Field(2, ge=0, le=20)

    @model_validator(mode="after")
    def _check(self) -> "SweepSpec":
        for section in ("grid", "zip"):
            for axis, values in getattr(self, section).items():
                if not values:
                    raise ValueError(f"{section}.{axis}: empty axis (give at least one value)")
        for axis, values in self.grid.items():
            if len(values) != len({_canonical(v) for v in values}):
                raise ValueError(f"grid.{axis}: repeated value (each value once)")
        lengths = {axis: len(v) for axis, v in self.zip.items()}
        if len(set(lengths.values())) > 1:
            listed = ", ".join(f"{a}: {n}" for a, n in lengths.items())
            raise ValueError(f"zip: axes must have equal lengths (got {listed})")
        rows = [_canonical(row) for row in zip(*self.zip.values())]
        if len(rows) != len(set(rows)):
            raise ValueError(f"zip: repeated combination of {', '.join(self.zip)} (each once)")
        both = set(self.grid) & set(self.zip)
        if both:
            raise ValueError(f"zip.{sorted(both)[0]}: also an axis of grid (use one of them)")
        for axis in self.axes:
            if axis in self.set:
                raise ValueError(f"set.{axis}: also a sweep axis (remove it from set)")
            if axis in HOOK_FIELDS.values() and getattr(self.hooks, _hook_of(axis)) is not None:
                raise ValueError(f"hooks.{_hook_of(axis)}: {axis} is also a sweep axis (remove one)")
        for axis in self.same_turbulence:
            if axis not in self.axes:
                raise ValueError(f"same_turbulence: {axis!r} is not an axis (axes: {', '.join(self.axes) or 'none'})")
        if self.fft_backend is not None:
            from ..optics.fourier import FFT_BACKENDS

            if self.fft_backend not in FFT_BACKENDS:
                raise ValueError(f"fft_backend: must be one of {', '.join(FFT_BACKENDS)} (got {self.fft_backend!r})")
        if self.pyramid_kernel == "numba":
            from ..wfs.kernels import numba_available

            if not numba_available():  # refused here, not in every case on the workers
                raise ValueError("pyramid_kernel: 'numba' is not installed (pip install 'polypwfs[jit]'), use 'numpy'")
        if self.task == "loop" and any(a.startswith(TASK_PREFIX) for a in self.axes):
            bad = next(a for a in self.axes if a.startswith(TASK_PREFIX))
            raise ValueError(f"grid.{bad}: task parameters need a task other than 'loop'")
        return self

    @property
    def axes(self) -> list[str]:
        """Every axis, grid first then zip, in spec order."""
        return list(self.grid) + list(self.zip)

    @property
    def dims(self) -> list[str]:
        """Dimensions of ``results.nc``: the grid axes, ``zip`` (if any), ``repeat``."""
        return [axis_dim(a) for a in self.grid] + (["zip"] if self.zip else []) + ["repeat"]

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json", exclude_none=True), sort_keys=False)


def _hook_of(field: str) -> str:
    return next(h for h, f in HOOK_FIELDS.items() if f == field)


def axis_dim(axis: str) -> str:
    """Dimension name of an axis: dots become underscores (``atmosphere.r0 -> atmosphere_r0``)."""
    return axis.replace(".", "_")


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def _format(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in err["loc"])
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        section = ".".join(str(x) for x in err["loc"][:-1])
        model = HooksSpec if section == "hooks" else SweepSpec
        allowed = ", ".join(model.model_fields)
        return f"{loc}: unknown key (allowed: {allowed})"
    if ":" in msg.split(" ")[0]:
        return msg
    value = err.get("input")
    got = f" (got {value!r})" if isinstance(value, (int, float, str)) and not isinstance(value, bool) else ""
    return f"{loc or 'spec'}: {msg}{got}"


def load_spec(source: str | Path | dict | SweepSpec) -> tuple[SweepSpec, Path]:
    """Validate a spec from a YAML file, a mapping or a :class:`SweepSpec`.

    Returns the spec and the folder relative to which ``base`` paths are resolved. Raises
    :class:`SpecError` with one line naming the key.
    """
    if isinstance(source, SweepSpec):
        return source, Path.cwd()
    root = Path.cwd()
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise SpecError(f"spec: file {str(path)!r} not found")
        try:
            source = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            first = str(exc).splitlines()[0]
            raise SpecError(f"spec: {path}: not valid YAML ({first})") from None
        root = path.parent
    if not isinstance(source, dict):
        raise SpecError(f"spec: expected a mapping of keys, got {type(source).__name__}")
    try:
        spec = SweepSpec.model_validate(source)
    except ValidationError as exc:
        raise SpecError(_format(exc)) from None
    _base_config(spec, root)  # unknown preset / missing file fails here, before any work
    return spec, root


def _base_config(spec: SweepSpec, root: Path) -> SystemConfig:
    base = spec.base
    path = Path(base) if Path(base).is_absolute() else root / base
    try:
        if base.endswith((".yaml", ".yml")) or path.is_file():
            if not path.is_file():
                raise SpecError(f"base: config file {str(path)!r} not found")
            return load_config(path)
        if base not in list_presets():
            raise SpecError(f"base: unknown preset {base!r} (available: {', '.join(list_presets())}, or a config .yaml)")
        return load_preset(base)
    except ConfigError as exc:
        raise SpecError(f"base: {exc}") from None


@dataclass(frozen=True)
class Case:
    """One case of a sweep.

    Attributes
    ----------
    index : tuple of int
        Position along ``SweepSpec.dims`` (grid axes, zip, repeat).
    coords : dict
        Axis name -> value as written in the spec, plus ``repeat``.
    config : SystemConfig
        The validated configuration (seed = the case's seed).
    params : dict
        ``task.*`` axis values (task parameters, not configuration).
    si : dict
        Axis name -> the value as the configuration holds it (SI numbers, lists of bands).
    case_id : str
        Content hash of everything that determines the result: configuration, task and its
        parameters, the step hook, what is saved, the pyramid's threads and the engine version.
    """

    index: tuple[int, ...]
    coords: dict[str, Any]
    config: SystemConfig
    params: dict[str, Any]
    si: dict[str, Any]
    case_id: str

    def label(self) -> str:
        return ", ".join(f"{k}={_short(v)}" for k, v in self.coords.items())


def _short(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    return str(value)


def fft_backend(spec: SweepSpec) -> str:
    """The pyramid's FFT library for every case: the spec's, else scipy.fft.

    Results agree between libraries to 1e-5 only, so the library is part of a case's identity.
    The default is scipy.fft (pocketfft), whose transforms are the same in every process: FFTW
    (``fft_backend: pyfftw``, about 1.5x faster per frame) plans with ``FFTW_MEASURE``, which
    times candidate algorithms, so two worker processes may pick different plans and differ in
    the last bits; choose it where that speed matters more than bit-identical reruns.
    """
    from ..optics.fourier import resolve_fft_backend

    return resolve_fft_backend(spec.fft_backend or "scipy")


def reference_config(spec: SweepSpec, root: Path) -> SystemConfig:
    """The base configuration with ``set``, the hooks and the spec's seed applied."""
    base = _base_config(spec, root)
    changes = dict(spec.set)
    for hook, field in HOOK_FIELDS.items():
        value = getattr(spec.hooks, hook)
        if value is not None:
            changes[field] = value
    if spec.seed is not None:
        changes["seed"] = spec.seed
    try:
        return base.updated(**changes)
    except ConfigError as exc:
        raise SpecError(f"set: {exc}") from None


def _lookup(data: dict, dotted: str) -> Any:
    for key in dotted.split("."):
        data = data[key]
    return data


def case_seed(spec_seed: int, seed_coords: dict[str, Any], repeat: int) -> int:
    """The seed of a case from the spec's seed and its coordinates.

    ``numpy.random.SeedSequence(spec_seed, spawn_key=h)`` with ``h`` four 32-bit words of the
    SHA-256 of the canonical JSON of the coordinates (SI values) and the repeat index: never the
    order of execution or the worker. A case with no seed-varying coordinate and ``repeat = 0``
    runs at ``spec_seed`` itself, so it replays a plain ``polypwfs run`` of its configuration.
    """
    if not seed_coords and repeat == 0:
        return int(spec_seed)
    digest = hashlib.sha256(_canonical({"coords": seed_coords, "repeat": repeat}).encode()).digest()
    key = tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))
    state = np.random.SeedSequence(spec_seed, spawn_key=key).generate_state(2, np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1]))  # < 2**63


def identity_config(config: SystemConfig) -> dict[str, Any]:
    """The configuration as it enters a case id: ``to_dict()`` without the :data:`LATER_FIELDS`
    that cannot act on this case."""
    data = config.to_dict()
    for field, acts in LATER_FIELDS.items():
        if not acts(data):
            section, name = field.split(".", 1)
            data[section].pop(name, None)
    return data


def expand_cases(spec: SweepSpec, root: Path | None = None) -> list[Case]:
    """Every case of the spec (grid x zip x repeats), each configuration validated.

    Raises :class:`SpecError` naming the axis and the value when a case's configuration is
    invalid.
    """
    root = Path.cwd() if root is None else root
    ref = reference_config(spec, root)
    spec_seed = ref.seed
    grid_axes, zip_axes = list(spec.grid), list(spec.zip)
    grid_index = itertools.product(*(range(len(spec.grid[a])) for a in grid_axes))
    n_zip = len(next(iter(spec.zip.values()))) if spec.zip else 1
    cases: list[Case] = []
    validated: dict[str, SystemConfig] = {}
    for gi in grid_index:
        for zi in range(n_zip):
            values = {a: spec.grid[a][i] for a, i in zip(grid_axes, gi)}
            values.update({a: spec.zip[a][zi] for a in zip_axes})
            config_changes = {a: v for a, v in values.items() if not a.startswith(TASK_PREFIX)}
            params = {a[len(TASK_PREFIX):]: v for a, v in values.items() if a.startswith(TASK_PREFIX)}
            key = _canonical(config_changes)
            if key not in validated:
                try:
                    validated[key] = ref.updated(**config_changes)
                except ConfigError as exc:
                    where = ", ".join(f"{a}={_short(v)}" for a, v in config_changes.items())
                    raise SpecError(f"case {where}: {exc}") from None
            cfg = validated[key]
            data = cfg.to_dict()
            si = {a: _lookup(data, a) for a in config_changes}
            si.update({f"{TASK_PREFIX}{k}": v for k, v in params.items()})
            seed_coords = {a: v for a, v in si.items() if a not in spec.same_turbulence}
            for r in range(spec.repeats):
                case_cfg = cfg.updated(seed=case_seed(spec_seed, seed_coords, r))
                ident = _canonical({
                    "config": identity_config(case_cfg), "task": spec.task, "params": params,
                    "step": spec.hooks.step, "save": sorted(set(spec.save)),
                    "threads": spec.threads_per_case, "fft": fft_backend(spec), "engine": ENGINE_VERSION,
                    # the compiled kernel (round-off apart from numpy's) enters only where chosen,
                    # so the ids of the cases computed before it existed are kept
                    **({"kernel": spec.pyramid_kernel} if spec.pyramid_kernel != "numpy" else {}),
                })
                case_id = hashlib.sha256(ident.encode()).hexdigest()[:20]
                index = tuple(gi) + ((zi,) if spec.zip else ()) + (r,)
                cases.append(Case(index, {**values, "repeat": r}, case_cfg, params, si, case_id))
    return cases
