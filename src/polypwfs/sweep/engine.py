"""The sweep engine on dask.distributed: calibrate once per sensor, one atomic result per case.

Driver (:func:`run_sweep`): expand the spec, skip the cases whose ``cases/<case-id>.nc`` is
already there, group the others by the configuration fields that need a rebuild
(:func:`polypwfs.simulation.loop.needs_rebuild`), submit one *prepare* task per group (build and
calibrate, or load the built system from the content-addressed cache) and one task per case that
depends on it, write each case's result as soon as it arrives, and rebuild ``results.nc`` from
``cases/`` at the end.

Worker (:func:`prepare_group`, :func:`run_case`): a built system is pickled once into
``CACHE/systems/<key>.pkl`` (atomically) and kept in the worker process for the next case of
the same group; every case starts from :meth:`AOSystem.reset` with the case's resettable fields
and seed, so a case's result depends on its configuration only, never on which worker ran it or
what ran before.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import pickle
import socket
import time
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable

import numpy as np
import xarray as xr

from ..io import atomic_path, save_dataset, write_json
from .spec import ENGINE_VERSION, TASK_PREFIX, Case, SpecError, SweepSpec, expand_cases, fft_backend, load_spec, reference_config

__all__ = ["run_sweep", "check_spec", "prepare_group", "run_case", "group_key", "build_config", "assemble_results", "case_overhead", "TASKS", "TIMING_VARIABLES"]

TASKS = {
    "loop": "polypwfs.sweep.engine:_loop_task",
    "og_band_edges": "polypwfs.studies.og_band_edges:band_edge_task",
}
"""Case tasks by name: the closed loop (default) and the studies' non-loop computations.
A spec may also name any ``"package.module:function"`` called as ``function(config, params)``
and returning a mapping of variable name -> number or ``xarray.DataArray``."""

TIMING_VARIABLES = ("frames_per_s", "wall_s", "case_wall_s")
"""Variables measuring the machine, not the physics: they differ between runs."""

_SYSTEMS: "OrderedDict[str, tuple[Any, int]]" = OrderedDict()
"""The built systems in this worker process, by group key, least recently used first, with
their pickled sizes [bytes] (see :func:`_system_for`)."""

SYSTEMS_MEMORY_FRACTION = 0.25
"""Share of a worker's memory limit (of the machine's memory per core outside dask) that the
built systems kept in a worker process may take, the current one aside."""


# --------------------------------------------------------------------------- grouping
def _flatten(data: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def build_config(case_config, reference):
    """The configuration a case's group is built with: the reference (base + ``set``) with the
    case's fields that need a rebuild; every other field comes back with :meth:`AOSystem.reset`."""
    from ..simulation.loop import needs_rebuild

    ref, case = _flatten(reference.to_dict()), _flatten(case_config.to_dict())
    rebuild = {k: v for k, v in case.items() if ref.get(k) != v and needs_rebuild(k, case_config)}
    try:
        return reference.updated(**rebuild)
    except ValueError:
        return case_config


def group_key(config, n_threads: int, fft: str, kernel: str = "numpy") -> str:
    """Content hash of a built system: its configuration (name aside), the pyramid's threads,
    FFT library and elementwise kernel (named only when not numpy's), the engine and package
    versions."""
    from .. import __version__

    data = config.to_dict()
    data.pop("name", None)
    extra = {"kernel": kernel} if kernel != "numpy" else {}
    payload = json.dumps({"config": data, "threads": n_threads, "fft": fft, "engine": ENGINE_VERSION, "version": __version__, **extra},
                         sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def _resets(config, system_config) -> dict[str, Any]:
    """Dotted fields where ``config`` differs from the built system's (``name`` aside)."""
    have = _flatten(system_config.to_dict())
    return {k: v for k, v in _flatten(config.to_dict()).items() if k != "name" and have.get(k) != v}


def _lut_grid(config) -> np.ndarray:
    og = config.optical_gain
    return np.geomspace(og.r0_min, og.r0_max, og.r0_points)


# --------------------------------------------------------------------------- worker side
def _load_system(path: Path) -> tuple[Any, int, str | None]:
    """A pickled system and its size, or (None, 0, warning) when missing or unreadable."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None, 0, None
    try:
        return pickle.loads(data), len(data), None
    except Exception as exc:  # a truncated or foreign file: rebuild it
        return None, 0, f"cache: {path.name} is unreadable ({type(exc).__name__}); rebuilding it"


def _systems_budget() -> float:
    """Bytes the kept systems may take in this process (:data:`SYSTEMS_MEMORY_FRACTION`)."""
    limit: float | None = None
    try:
        from distributed import get_worker

        limit = get_worker().memory_manager.memory_limit
    except Exception:  # not in a dask worker, or a worker without a limit
        pass
    if not limit:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        limit = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / cores
    return SYSTEMS_MEMORY_FRACTION * float(limit)


def _system_for(info: dict) -> tuple[Any, bool, str | None]:
    """The group's system in this process: memory, then the cache, else built here.

    A worker keeps the systems it used (least recently used dropped first) while their pickled
    sizes fit in :func:`_systems_budget`, so a sweep whose consecutive cases alternate between
    sensors (a study's claim panel: every sensor at one condition) loads each system from the
    cache once per worker, not once per case; the current system is always kept.
    """
    from ..config import validate_config
    from ..simulation.loop import build

    key = info["key"]
    if key in _SYSTEMS:
        _SYSTEMS.move_to_end(key)
        return _SYSTEMS[key][0], False, None
    path = Path(info["path"])
    system, size, warning = _load_system(path)
    built = system is None
    if built:
        system = build(validate_config(info["config"]), n_threads=info["threads"], fft_backend=info["fft"],
                       kernel=info.get("kernel", "numpy"))
        data = pickle.dumps(system, protocol=pickle.HIGHEST_PROTOCOL)
        size = len(data)
        try:
            with atomic_path(path) as tmp:
                tmp.write_bytes(data)
        except OSError as exc:  # a read-only or absent cache folder on this machine
            warning = f"cache: cannot write {path} ({exc.strerror}); the system is kept in memory only"
        del data
    budget = _systems_budget() - size
    while _SYSTEMS and sum(n for _, n in _SYSTEMS.values()) > budget:
        _SYSTEMS.popitem(last=False)
    _SYSTEMS[key] = (system, size)
    return system, built, warning


def prepare_group(info: dict, lut_configs: list[dict]) -> dict:
    """Build and calibrate a group once (or load it from the cache), and its OG look-up tables.

    Returns ``info`` plus ``built`` (a calibration ran), ``luts_built``, ``prepare_s``,
    ``warning`` and ``error`` (one line when the build itself fails: the group's cases are then
    recorded as failed with it).
    """
    from ..config import validate_config
    from ..optical_gain.lut import load_or_build_lut, lut_key

    t0 = time.perf_counter()
    out = dict(info, built=False, luts_built=0, warning=None, error=None, start=time.time(), worker=_worker_name())
    try:
        system, out["built"], out["warning"] = _system_for(info)
        lut_dir = Path(info["cache"]) / "luts"
        for data in lut_configs:
            cfg = validate_config(data)
            grid = _lut_grid(cfg)
            if not (lut_dir / f"og-lut-{lut_key(cfg, grid)}.nc").exists():
                out["luts_built"] += 1
            load_or_build_lut(cfg, grid, lut_dir, basis=system.basis)
    except Exception as exc:
        out["error"] = f"build: {_one_line(exc)}"
    out["prepare_s"] = time.perf_counter() - t0
    out["end"] = time.time()
    return out


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def _import(path: str) -> Callable:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def _loop_task(system, config, payload: dict, timings: dict | None = None) -> tuple[dict, Any]:
    """One closed loop on the group's system; variables and the telemetry.

    The OG compensator is the one :func:`~polypwfs.simulation.loop.run` attaches from the
    configuration (``optical_gain.tracking`` / ``compensation``, set by ``hooks:``), or the
    :class:`~polypwfs.optical_gain.compensation.OpticalGainCompensator` a ``hooks.step`` factory
    returns (its look-up table is on ``system.lut`` before the factory is called); the table is
    cached with the built systems.

    ``timings`` (optional) receives the wall times of the phases [s]: ``reset_s``
    (:meth:`AOSystem.reset`), ``hook_s`` (look-up table and step-hook factory), ``run_s`` (the whole
    :func:`~polypwfs.simulation.loop.run` call), ``frames_s`` (its frames, the loop's own
    ``wall_s``; ``frames_cpu_s`` their CPU time) and ``outputs_s`` (the variables below).
    """
    from ..simulation.loop import run

    timings = {} if timings is None else timings
    t0 = time.perf_counter()
    system.reset(**_resets(config, system.config))
    t1 = time.perf_counter()
    lut_cache = Path(payload["cache"]) / "luts"
    og = config.optical_gain
    if payload["step"] and (og.tracking or (og.compensation and og.source in ("tracker", "lut"))):
        system.optical_gain_lut(lut_cache)  # kept on the system: a step factory may build its own compensator
    user = _import(payload["step"])(system, payload["coords"]) if payload["step"] else None
    t2 = time.perf_counter()
    result = run(system, step_hook=user, lut_cache=lut_cache)
    t3 = time.perf_counter()
    timings.update(reset_s=t1 - t0, hook_s=t2 - t1, run_s=t3 - t2, frames_s=float(result.summary["wall_s"]),
                   frames_cpu_s=float(result.summary["frames_cpu_s"]))
    s = result.summary
    if not np.isfinite(s["residual_rms_nm"]):
        raise FloatingPointError("loop diverged: the residual rms is not finite")
    out: dict[str, Any] = {k: s[k] for k in ("strehl_k", "strehl_k_marechal", "residual_rms_nm", "frames_per_s", "wall_s", "frames")}
    tel = result.telemetry
    if "r0_fit" in tel:
        t, r0 = tel["og_time"].values, tel["r0_fit"].values
        keep = (t > config.optical_gain.window) & np.isfinite(r0)  # the first window is still filling
        out["r0_mean_m"] = float(np.mean(r0[keep])) if keep.any() else float("nan")
        out["r0_std_m"] = float(np.std(r0[keep])) if keep.any() else float("nan")
        out["r0_fits"] = int(keep.sum())
    if "ratio_tracked" in tel and "ratio_true" in tel:
        # rms over the non-reference bands and the modes of (tracked ratio, averaged over the run
        # after the first window) - (true ratio from the closed-loop PSF of the last frames)
        t = tel["og_time"].values
        keep = t > config.optical_gain.window
        tracked = tel["ratio_tracked"].values[keep] if keep.any() else tel["ratio_tracked"].values[-1:]
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(tracked, axis=0) if np.isfinite(tracked).any() else np.full(tracked.shape[1:], np.nan)
        true = tel["ratio_true"].values
        ref = np.all(np.isclose(true, 1.0) | ~np.isfinite(true), axis=1)  # the reference band
        err = (mean - true)[~ref]
        out["ratio_rms_error"] = float(np.sqrt(np.nanmean(err**2))) if np.isfinite(err).any() else float("nan")
    if "og" in payload["save"]:
        for name in ("ratio_tracked", "r0_fit", "optical_gains", "og_true", "ratio_true"):
            if name in tel:
                da = tel[name]
                out[f"og_{name}" if not name.startswith("og_") else name] = xr.DataArray(
                    da.values, dims=da.dims, coords={d: tel[d].values for d in da.dims if d in tel.coords}, attrs=da.attrs)
    if "psd" in payload["save"] and result.psd is not None:
        out["psd"] = xr.DataArray(result.psd, dims=["psd_frequency"], coords={"psd_frequency": result.psd_frequency},
                                  attrs={"units": "m2 m2", "long_name": "residual OPD PSD, radially averaged"})
    if "psf" in payload["save"]:
        out["psf"] = xr.DataArray(result.psf, dims=["psf_y", "psf_x"],
                                  attrs={"units": "Strehl", "sampling_lambda_over_d": result.psf_sampling})
    telemetry = result.telemetry if "telemetry" in payload["save"] else None
    timings["outputs_s"] = time.perf_counter() - t3
    return out, telemetry


def _worker_name() -> str:
    """This process on this machine (a dask worker is one process)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def run_case(payload: dict, group: dict | None) -> tuple[xr.Dataset, Any]:
    """Compute one case; a case that raises comes back with ``status = 1`` and its error.

    Returns the case's Dataset (scalars, ``psd``/``psf`` when saved; attributes: case id,
    coordinates, seed, configuration, status, error, ``timings``) and its telemetry (or None).
    ``timings`` (JSON) holds where the case's time went on the worker: ``start``/``end`` (epoch
    [s]), ``worker``, ``cpu_s`` (process CPU time), and the wall times ``config_s`` (validation),
    ``system_s`` (the group's system: memory, cache file or build), the loop phases of
    :func:`_loop_task` and ``dataset_s`` (this Dataset); ``case_wall_s`` is their sum.
    """
    from ..config import validate_config

    timings: dict[str, Any] = {"start": time.time(), "worker": _worker_name()}
    t0, c0 = time.perf_counter(), time.process_time()
    config = validate_config(payload["config"])
    timings["config_s"] = time.perf_counter() - t0
    variables: dict[str, Any] = {}
    telemetry, error, built, warning = None, None, False, None
    try:
        if group is not None and group.get("error"):
            raise RuntimeError(group["error"])
        if payload["task"] == "loop":
            t1 = time.perf_counter()
            system, built, warning = _system_for(group)
            timings["system_s"] = time.perf_counter() - t1
            variables, telemetry = _loop_task(system, config, payload, timings)
        else:
            t1 = time.perf_counter()
            variables = dict(_import(TASKS.get(payload["task"], payload["task"]))(config, payload["params"]))
            timings["task_s"] = time.perf_counter() - t1
    except Exception as exc:  # recorded, the sweep goes on
        error = _one_line(exc)
    t2 = time.perf_counter()
    ds = xr.Dataset()
    for name, value in variables.items():
        ds[name] = value if isinstance(value, xr.DataArray) else xr.DataArray(np.asarray(value))
    ds["status"] = xr.DataArray(np.int8(error is not None), attrs={"flag_values": "0 1", "flag_meanings": "ok failed"})
    ds.attrs.update(
        case_id=payload["case_id"], coords=json.dumps(payload["coords"]), seed=int(config.seed),
        config=config.to_yaml(), task=payload["task"], error=error or "", built_system=int(built),
        warning=warning or "",
    )
    t_end = time.perf_counter()
    ds["case_wall_s"] = xr.DataArray(t_end - t0, attrs={"units": "s"})
    timings.update(dataset_s=t_end - t2, cpu_s=time.process_time() - c0, end=time.time())
    ds.attrs["timings"] = json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in timings.items()})
    return ds, telemetry


# --------------------------------------------------------------------------- driver side
def _case_path(out: Path, case: Case) -> Path:
    return out / "cases" / f"{case.case_id}.nc"


def _read_case(path: Path) -> xr.Dataset | None:
    try:
        return xr.load_dataset(path, engine="h5netcdf")
    except Exception:
        return None


def _coordinate(values: list[Any]) -> np.ndarray:
    """SI numbers as floats (None -> NaN), integers and bools kept, lists as comma-joined strings."""
    if all(isinstance(v, bool) for v in values):
        return np.array(values, bool)
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return np.array(values, np.int64)
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) or v is None for v in values):
        return np.array([np.nan if v is None else float(v) for v in values])
    return np.array([",".join(map(str, v)) if isinstance(v, (list, tuple)) else str(v) for v in values])


def _axis_values(spec: SweepSpec, cases: list[Case], axis: str, position: int) -> list[Any]:
    """The SI values along one axis, ordered by the axis index."""
    values: dict[int, Any] = {}
    for case in cases:
        values.setdefault(case.index[position], case.si[axis])
    return [values[i] for i in sorted(values)]


def assemble_results(spec: SweepSpec, cases: list[Case], out: Path, loaded: dict[str, xr.Dataset] | None = None) -> xr.Dataset:
    """``results.nc`` from ``cases/``: one Dataset with the spec's axes as dimensions.

    Missing cases (not computed, or lost with their worker) are NaN with ``status = 1``.
    ``loaded`` (optional): case id -> the Dataset as written to ``cases/`` (the driver keeps the
    ones it read or wrote in this run); the other cases are read from their files.
    """
    dims = spec.dims
    shape = [len(spec.grid[a]) for a in spec.grid] + ([len(next(iter(spec.zip.values())))] if spec.zip else []) + [spec.repeats]
    loaded = dict(loaded or {})
    for c in cases:
        if loaded.get(c.case_id) is None:
            loaded[c.case_id] = _read_case(_case_path(out, c))
    arrays: dict[str, np.ndarray] = {}
    templates: dict[str, xr.DataArray] = {}
    status = np.ones(shape, np.int8)
    error = np.full(shape, "not computed", dtype=object)
    case_ids = np.empty(shape, dtype=object)
    for case in cases:
        case_ids[case.index] = case.case_id
        ds = loaded[case.case_id]
        if ds is None:
            continue
        status[case.index] = int(ds["status"])
        error[case.index] = ds.attrs.get("error", "")
        for name, da in ds.data_vars.items():
            if name == "status":
                continue
            if name not in arrays:
                templates[name] = da
                arrays[name] = np.full(shape + list(da.shape), np.nan)
            if da.shape == templates[name].shape:
                arrays[name][case.index] = da.values
    result = xr.Dataset()
    for name in sorted(arrays, key=lambda n: (n in ("psd", "psf"), n)):
        t = templates[name]
        coords = {d: t.coords[d].values for d in t.dims if d in t.coords}
        result[name] = xr.DataArray(arrays[name], dims=dims + list(t.dims), coords=coords, attrs=t.attrs)
    result["status"] = xr.DataArray(status, dims=dims, attrs={"flag_values": "0 1", "flag_meanings": "ok failed"})
    result["error"] = xr.DataArray(error.astype(str), dims=dims)
    result["case_id"] = xr.DataArray(case_ids.astype(str), dims=dims)
    for position, axis in enumerate(spec.grid):
        result.coords[dims[position]] = _coordinate(_axis_values(spec, cases, axis, position))
    if spec.zip:
        z = len(spec.grid)
        for axis in spec.zip:
            result.coords[axis.replace(".", "_")] = ("zip", _coordinate(_axis_values(spec, cases, axis, z)))
    result.coords["repeat"] = np.arange(spec.repeats)
    for name in result.coords:
        if name.startswith(("atmosphere_", "telescope_")) and result[name].dtype.kind == "f":
            result[name].attrs["units"] = "m" if name.rsplit("_", 1)[-1] in ("r0", "L0", "diameter") else ""
    for name, unit in (("strehl_k", "1"), ("residual_rms_nm", "nm"), ("frames_per_s", "1/s"), ("wall_s", "s")):
        if name in result:
            result[name].attrs.setdefault("units", unit)
    from .. import __version__

    result.attrs.update(
        name=spec.name, spec=spec.to_yaml(), task=spec.task, n_cases=len(cases),
        n_failed=int(status.sum()), engine_version=ENGINE_VERSION, polypwfs_version=__version__,
    )
    return result


def check_spec(spec: SweepSpec, root: Path) -> list[Case]:
    """Expand the cases and import the task and the step hook, on the driver, before any work.

    Raises :class:`SpecError` (one line naming the key).
    """
    cases = expand_cases(spec, root)
    for key, target in (("task", TASKS.get(spec.task, spec.task)), ("hooks.step", spec.hooks.step)):
        if target is None:
            continue
        if ":" not in target:
            raise SpecError(f"{key}: unknown task {target!r} (available: {', '.join(TASKS)}, or 'package.module:function')")
        try:
            fn = _import(target)
        except (ImportError, AttributeError) as exc:
            raise SpecError(f"{key}: cannot import {target!r} ({_one_line(exc)})") from None
        if not callable(fn):
            raise SpecError(f"{key}: {target!r} is not callable")
    return cases


def _default_workers(threads_per_case: int) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // threads_per_case)


def run_sweep(
    spec: str | Path | dict | SweepSpec,
    out: str | Path,
    client=None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    cache: str | Path | None = None,
    progress: Callable[[dict], None] | None = None,
) -> xr.Dataset:
    """Run a sweep and return ``results.nc`` as an :class:`xarray.Dataset`.

    Parameters
    ----------
    spec : path to a YAML spec, a mapping, or a :class:`SweepSpec`
    out : folder; ``out/cases/<case-id>.nc`` per case (existing ones are not recomputed),
        ``out/results.nc``, ``out/summary.json``, ``out/spec.yaml``
    client : dask.distributed.Client, optional
        Run on the user's client. Otherwise ``scheduler`` (``tcp://HOST:PORT``) or a
        ``LocalCluster`` of ``workers`` processes (default: one per core / threads_per_case),
        one thread each.
    cache : folder of the built systems and OG look-up tables (default ``out/cache``); on a
        cluster it must be on a file system every worker sees, or each machine builds its own.
    progress : callable, optional
        Called with event mappings: ``{"event": "start", "total", "done", "dashboard"}``,
        ``{"event": "case", "label", "status", "error", "done", "failed", "total"}``,
        ``{"event": "warning", "message"}``.

    Notes
    -----
    The in-memory Dataset's ``attrs["summary"]`` (JSON) holds this invocation's counts: cases
    computed, resumed, failed, calibrations, wall time; ``summary.json`` holds the same.
    """
    t_start = time.perf_counter()
    spec, root = load_spec(spec)
    cases = check_spec(spec, root)
    out = Path(out).resolve()
    cache_dir = Path(cache).resolve() if cache is not None else out / "cache"
    (out / "cases").mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "spec.yaml") as tmp:
        tmp.write_text(spec.to_yaml())
    emit = progress or (lambda event: None)

    todo: list[Case] = []
    kept = _KeptCases()
    for case in cases:
        path = _case_path(out, case)
        if path.exists():
            ds = _read_case(path)
            if ds is None:
                emit({"event": "warning", "message": f"{path.name}: unreadable case file, computing the case again"})
                path.unlink()
            else:
                kept.add(case.case_id, ds)
        if not path.exists():
            todo.append(case)
    resumed = len(cases) - len(todo)
    summary = {"cases": len(cases), "resumed": resumed, "computed": 0, "failed": 0, "calibrations": 0, "luts_built": 0, "prepare_s": 0.0}
    emit({"event": "start", "total": len(cases), "done": resumed, "dashboard": None})
    t_compute = time.perf_counter()
    if todo:
        summary.update(_compute(spec, root, todo, out, cache_dir, client, workers, scheduler, emit, len(cases), resumed, kept))
    t_assemble = time.perf_counter()
    results = assemble_results(spec, cases, out, kept.cases)
    save_dataset(results, out / "results.nc")
    # fixed (per-sweep, not per-case) driver costs: spec expansion and resume check, grouping and
    # submission, and the final assembly of results.nc
    summary["driver_setup_s"] = round(summary.get("driver_setup_s", 0.0) + t_compute - t_start, 3)
    summary["assemble_s"] = round(time.perf_counter() - t_assemble, 3)
    summary["failed"] = int(results["status"].sum())
    summary["wall_s"] = round(time.perf_counter() - t_start, 3)
    write_json(out / "summary.json", summary)
    results.attrs["summary"] = json.dumps(summary)
    return results


class _KeptCases:
    """The case Datasets the driver read or wrote in this run, for ``results.nc`` (not read again),
    up to :attr:`limit` bytes of data (beyond, the files are read at the end)."""

    limit = 256 * 2**20

    def __init__(self) -> None:
        self.cases: dict[str, xr.Dataset] = {}
        self.nbytes = 0

    def add(self, case_id: str, ds: xr.Dataset) -> None:
        if self.nbytes + ds.nbytes <= self.limit:
            self.cases[case_id] = ds
            self.nbytes += ds.nbytes


def _compute(spec, root, todo, out, cache_dir, client, workers, scheduler, emit, total, resumed, kept=None) -> dict:
    from contextlib import ExitStack

    from dask.distributed import Client, LocalCluster, as_completed

    t_enter = time.perf_counter()
    import h5netcdf  # noqa: F401  (the case files' writer: imported once here, not in the first case's delivery)

    reference = reference_config(spec, root)
    threads, fft = spec.threads_per_case, fft_backend(spec)
    groups: dict[str, dict] = {}
    members: dict[str, list[Case]] = {}
    for case in todo:
        if spec.task != "loop":
            break
        cfg = build_config(case.config, reference)
        key = group_key(cfg, threads, fft, spec.pyramid_kernel)
        groups.setdefault(key, {"key": key, "config": cfg.to_dict(explicit=True), "threads": threads, "fft": fft,
                                "kernel": spec.pyramid_kernel, "cache": str(cache_dir),
                                "path": str(cache_dir / "systems" / f"{key}.pkl")})
        members.setdefault(key, []).append(case)
    cluster_s = 0.0
    with ExitStack() as stack:
        t_cluster = time.perf_counter()
        if client is None:
            if scheduler:
                client = stack.enter_context(Client(scheduler))
            else:
                import logging

                n = workers or _default_workers(threads)
                cluster = stack.enter_context(LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                    silence_logs=logging.ERROR,
                ))
                client = stack.enter_context(Client(cluster))
        cluster_s = time.perf_counter() - t_cluster
        emit({"event": "start", "total": total, "done": resumed, "dashboard": client.dashboard_link})
        from ..optical_gain.lut import lut_key

        group_futures = {}
        for key, info in groups.items():
            luts, seen = [], set()
            for case in members[key]:
                og = case.config.optical_gain
                if og.tracking or (og.compensation and og.source in ("tracker", "lut")):  # as run() needs it
                    lk = lut_key(case.config, _lut_grid(case.config))
                    if lk not in seen:
                        seen.add(lk)
                        luts.append(case.config.to_dict(explicit=True))
            group_futures[key] = client.submit(prepare_group, info, luts, key=f"polypwfs-prepare-{key}",
                                               pure=False, retries=spec.retries, priority=len(todo) + 1)
        case_futures = {}
        group_of = {c.case_id: key for key, m in members.items() for c in m}
        # in the spec's order (grid major, zip minor), not group by group: a study puts the cases
        # of its claim first (``limiting_magnitude``: r0 = 8 cm, compensated, every sensor). The
        # priority enforces it (dask otherwise breaks ties between single-task submissions by key,
        # i.e. by case-id hash); the builds come first. A worker changing group loads that
        # group's system from the cache (_system_for).
        for i, case in enumerate(todo):
            key = group_of.get(case.case_id)
            payload = {
                "config": case.config.to_dict(explicit=True), "params": case.params, "coords": case.si, "task": spec.task,
                "step": spec.hooks.step, "save": list(spec.save), "case_id": case.case_id, "cache": str(cache_dir),
            }
            fut = client.submit(run_case, payload, group_futures.get(key), key=f"polypwfs-case-{case.case_id}",
                                pure=False, retries=spec.retries, priority=len(todo) - i)
            case_futures[fut] = case
        counts = {"computed": 0, "failed": 0, "calibrations": 0, "luts_built": 0, "prepare_s": 0.0,
                  "cluster_start_s": round(cluster_s, 3),
                  "driver_setup_s": round(time.perf_counter() - t_enter - cluster_s, 3)}
        done = resumed
        timeline: list[dict] = []
        for fut in as_completed(list(case_futures)):
            case = case_futures.pop(fut)
            try:
                ds, telemetry = fut.result()
            except Exception as exc:  # the worker died past the allowed failures, or similar
                ds, telemetry = None, None
                error = f"not computed: {_one_line(exc)}"
            else:
                received = time.time()
                save_dataset(ds, _case_path(out, case))
                if kept is not None:
                    kept.add(case.case_id, ds)
                if telemetry is not None:
                    save_dataset(telemetry, out / "telemetry" / f"{case.case_id}.nc")
                timeline.append(dict(json.loads(ds.attrs.get("timings", "{}")), case_wall_s=float(ds["case_wall_s"]),
                                     received=received, written=time.time(), group=group_of.get(case.case_id)))
                error = ds.attrs["error"] or None
                counts["calibrations"] += int(ds.attrs.get("built_system", 0))
                if ds.attrs.get("warning"):
                    emit({"event": "warning", "message": ds.attrs["warning"]})
            fut.release()
            done += 1
            counts["computed"] += ds is not None
            counts["failed"] += error is not None
            emit({"event": "case", "label": case.label(), "case_id": case.case_id, "status": 1 if error else 0,
                  "error": error, "done": done, "failed": counts["failed"], "total": total})
        prepared: dict[str, dict] = {}
        for key, fut in group_futures.items():
            try:
                info = fut.result()
            except Exception as exc:
                emit({"event": "warning", "message": f"group {key}: {_one_line(exc)}"})
                continue
            prepared[key] = info
            counts["calibrations"] += int(info["built"])
            counts["luts_built"] += int(info["luts_built"])
            counts["prepare_s"] = round(counts["prepare_s"] + info["prepare_s"], 3)
            if info["warning"]:
                emit({"event": "warning", "message": info["warning"]})
    counts["overhead"] = case_overhead(timeline, prepared)
    return counts


def case_overhead(timeline: list[dict], prepared: dict[str, dict] | None = None) -> dict:
    """Where the computed cases' time went outside their loop frames (the ``overhead`` summary).

    Per case, the overhead is everything between the end of the previous task on its worker and
    the moment its file is written by the driver, except the loop's own frames:

        overhead = (case_wall_s - frames_s)          on the worker: validation, system, reset,
                                                     run() outside the frames, outputs, Dataset
                 + idle_s                            the worker idle before the case: start minus
                                                     the later of its previous task's end on that
                                                     worker and its group's prepare end
                 + written - end                     result transfer to the driver, the driver's
                                                     notification and its atomic write

    (a worker's first case with no prepare before it has none: the worker's start and the
    calibrations are not per-case costs). ``fraction`` = total overhead / total ``case_wall_s``;
    ``fraction_after_first`` the same without each worker's first case (which also pays the
    process's one-off imports and first use of its system); ``cpu_fraction`` = 1 - the frames'
    CPU time / the case's CPU time on the worker (the in-worker share, robust to a loaded machine). Parameters:
    ``timeline`` one mapping per computed case (``run_case``'s ``timings`` with
    ``case_wall_s``, ``received``, ``written``, ``group``), ``prepared`` the prepare tasks' results
    by group key (``start``, ``end``, ``worker``). All means are over the loop cases [s]; the
    worker and driver clocks are assumed to agree (one machine; on a cluster, NTP's few ms).
    """
    rows = [t for t in timeline if "frames_s" in t and "end" in t]
    if not rows:
        return {"cases": 0}
    prepared = prepared or {}
    tasks = sorted([(t["start"], t["end"], t["worker"], i) for i, t in enumerate(rows)]
                   + [(g["start"], g["end"], g["worker"], None) for g in prepared.values() if "start" in g])
    previous: dict[str, float] = {}
    idle = [0.0] * len(rows)
    first = {min((t["start"], i) for i, t in enumerate(rows) if t["worker"] == w)[1] for w in {t["worker"] for t in rows}}
    for start, end, worker, i in tasks:
        if i is not None:
            ready = max(previous.get(worker, -np.inf), prepared.get(rows[i].get("group"), {}).get("end", -np.inf))
            idle[i] = max(start - ready, 0.0) if np.isfinite(ready) else 0.0
        previous[worker] = end
    def fraction(idx: list[int]) -> float:
        if not idx:
            return float("nan")
        total = sum(rows[i]["case_wall_s"] - rows[i]["frames_s"] + idle[i] + rows[i]["written"] - rows[i]["end"] for i in idx)
        return round(total / sum(rows[i]["case_wall_s"] for i in idx), 4)

    phases = ("config_s", "system_s", "reset_s", "hook_s", "run_s", "frames_s", "outputs_s", "dataset_s", "cpu_s", "frames_cpu_s")
    mean = {k: float(np.mean([t.get(k, 0.0) for t in rows])) for k in phases}
    mean["run_outside_frames_s"] = mean.pop("run_s") - mean["frames_s"]
    case_wall = float(np.mean([t["case_wall_s"] for t in rows]))
    worker = case_wall - mean["frames_s"]
    transfer = float(np.mean([t["received"] - t["end"] for t in rows]))
    write = float(np.mean([t["written"] - t["received"] for t in rows]))
    per_case = worker + float(np.mean(idle)) + transfer + write
    return {
        "cases": len(rows), "case_wall_s": round(case_wall, 4), "per_case_s": round(per_case, 4),
        "fraction": fraction(list(range(len(rows)))),
        "fraction_after_first": fraction([i for i in range(len(rows)) if i not in first]),
        "cpu_fraction": round(1.0 - mean["frames_cpu_s"] / mean["cpu_s"], 4) if mean["cpu_s"] > 0 else float("nan"),
        "worker_outside_frames_s": round(worker, 4), "idle_s": round(float(np.mean(idle)), 4),
        "transfer_s": round(transfer, 4), "write_s": round(write, 4),
        **{k: round(v, 4) for k, v in mean.items()},
    }
