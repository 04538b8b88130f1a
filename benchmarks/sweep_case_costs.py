"""CPU cost of the pieces of a sweep case outside its loop frames, in one process.

On the demo system of ``sweep_scaling.py`` (Z+Y, 100 KL modes, noise-free, 1 thread, BLAS
single-threaded as in a dask worker): ``AOSystem.reset`` to a new seed (the atmosphere drawn)
and to a new r0 at the same seed (the kept draw copied), loading the pickled system from the
cache (size and CPU), writing a case file with ``polypwfs.io.save_dataset`` (xarray) and with
h5netcdf directly (the alternative that was measured and not taken), reading it back, and the
configuration's YAML. CPU seconds (``time.process_time``), best of ``REPEATS``, so a loaded
machine distorts them little. Prints one JSON line (milliseconds).
"""

from __future__ import annotations

import json
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as dask's nanny sets it for its workers

REPEATS = 7


def best_cpu_ms(fn, repeats: int = REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        c0 = time.process_time()
        fn()
        best = min(best, time.process_time() - c0)
    return round(best * 1e3, 2)


def main() -> dict:
    import h5netcdf
    import numpy as np
    import xarray as xr

    sys.path.insert(0, str(Path(__file__).parent))
    from sweep_scaling import SPEC

    from polypwfs.io import atomic_path, save_dataset
    from polypwfs.simulation.loop import build
    from polypwfs.sweep.engine import check_spec
    from polypwfs.sweep.spec import load_spec

    spec, root = load_spec(SPEC)
    config = check_spec(spec, root)[0].config
    system = build(config, n_threads=1)
    blob = pickle.dumps(system, protocol=pickle.HIGHEST_PROTOCOL)
    seeds = iter(range(1000, 2000))
    r0 = iter(np.linspace(0.08, 0.16, 1000))
    out = {"benchmark": "sweep_case_costs", "system_pickle_mb": round(len(blob) / 2**20, 1),
           "unpickle_system_ms": best_cpu_ms(lambda: pickle.loads(blob)),
           "reset_new_seed_ms": best_cpu_ms(lambda: system.reset(seed=next(seeds))),
           "reset_same_seed_new_r0_ms": best_cpu_ms(lambda: system.reset(**{"atmosphere.r0": float(next(r0))})),
           "config_yaml_ms": best_cpu_ms(config.to_yaml)}
    ds = xr.Dataset({name: xr.DataArray(np.float64(1.5)) for name in
                     ("strehl_k", "strehl_k_marechal", "residual_rms_nm", "frames_per_s", "wall_s", "case_wall_s")})
    ds["frames"] = xr.DataArray(np.int64(250))
    ds["status"] = xr.DataArray(np.int8(0), attrs={"flag_values": "0 1", "flag_meanings": "ok failed"})
    ds.attrs.update(case_id="0" * 20, coords="{}", seed=1, config=config.to_yaml(), task="loop", error="", built_system=0, warning="")

    def direct(path):  # the same file, atomically, without xarray
        with atomic_path(path) as tmp, h5netcdf.File(tmp, "w") as f:
            for name, v in ds.data_vars.items():
                var = f.create_variable(name, (), data=v.values)
                if v.dtype.kind == "f":
                    var.attrs["_FillValue"] = np.nan
                var.attrs.update(v.attrs)
            f.attrs.update(ds.attrs)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "case.nc"
        out["write_case_xarray_ms"] = best_cpu_ms(lambda: save_dataset(ds, path))
        out["write_case_h5netcdf_ms"] = best_cpu_ms(lambda: direct(Path(tmp) / "direct.nc"))
        out["read_case_ms"] = best_cpu_ms(lambda: xr.load_dataset(path, engine="h5netcdf"))
    out["loadavg"] = Path("/proc/loadavg").read_text().split()[:3]
    return out


if __name__ == "__main__":
    print(json.dumps(main()))
