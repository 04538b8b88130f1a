# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # A sweep on a cluster
#
# The paper's results each take tens of closed loops: a grid of sensors, seeing conditions,
# magnitudes or frame rates. A *sweep* describes such a grid over one base configuration and
# runs it on [dask.distributed](https://distributed.dask.org): each sensor is calibrated once,
# each case is written to disk as soon as it is done, an interrupted sweep resumes where it
# stopped, and the results come back as one xarray Dataset with the axes as dimensions
# ([Sweeps](../sweeps.md)).
#
# This tutorial runs a small grid on a `LocalCluster`, then the same grid on a scheduler that
# was already running (as on a real cluster, where `dask scheduler` and `dask worker` run on
# other machines), interrupts a sweep and resumes it, and plots the results from `results.nc`.

# %%
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import xarray as xr
from dask.distributed import Client, LocalCluster

from polypwfs import run_sweep

# %% [markdown]
# ## The spec
#
# A spec is a YAML file or the same mapping in Python. Two sensors (a single-band H pyramid and a
# polychromatic J + H one) times two seeing conditions, on the small `demo` system, noise-free,
# 0.1 s per case: four cases, two calibrations.

# %%
spec = {
    "name": "tutorial-sweep",
    "base": "demo",
    "set": {"source.magnitude": None, "detector.kind": "ideal", "pyramid.wavelengths_per_band": 1,
            "dm.n_modes": 30, "run.duration": "0.1 s", "run.settle_time": "0.02 s"},
    "grid": {"pyramid.bands": [["H"], ["J", "H"]], "atmosphere.r0": ["8 cm", "16 cm"]},
    "hooks": {"og_tracking": False, "og_compensation": False},
    "save": ["summary", "psd"],
}
Path("spec.yaml").write_text(json.dumps(spec))  # JSON is YAML: the same spec for the command line

# %% [markdown]
# ## On a LocalCluster
#
# Give `run_sweep` a dask `Client`. A `LocalCluster` of one single-threaded worker process per
# core is what `polypwfs sweep` starts by itself when it gets no `--scheduler`.

# %%
cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=":0")
client = Client(cluster)
t0 = time.perf_counter()
local = run_sweep(spec, "sweep-local", client)
print(f"{time.perf_counter() - t0:.0f} s;", json.loads(local.attrs["summary"]))
client.close()
cluster.close()
local

# %% [markdown]
# ## On a running scheduler
#
# On a cluster you start a scheduler once, and workers on every node that point at it:
#
# ```bash
# dask scheduler --port 8786
# dask worker tcp://head:8786 --nworkers 16 --nthreads 1 --memory-limit 6GiB
# ```
#
# Here both run on this machine (on the loopback address), as subprocesses; the scheduler
# writes its address to a file. A sweep then only needs that address. The built systems are
# cached in a folder: on a real cluster it must be on a file system every worker sees
# (`--cache /shared/polypwfs-cache`). We reuse the local sweep's, so nothing is calibrated
# again.

# %%
dask_cli = [sys.executable, "-m", "dask"]  # the `dask` command of this environment
scheduler = subprocess.Popen([*dask_cli, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                              "--scheduler-file", "scheduler.json"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
deadline = time.monotonic() + 120
while True:  # the file appears, and is complete, once the scheduler listens
    try:
        address = json.loads(Path("scheduler.json").read_text())["address"]
        break
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        if time.monotonic() > deadline or scheduler.poll() is not None:
            raise RuntimeError("dask scheduler did not start") from None
        time.sleep(0.2)
worker = subprocess.Popen([*dask_cli, "worker", address, "--host", "127.0.0.1", "--nworkers", "2", "--nthreads", "1",
                           "--no-dashboard"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
print("scheduler at", address)

# %% [markdown]
# ## Interrupted, then resumed, on that scheduler
#
# Start the same sweep from the command line on the running scheduler (`polypwfs sweep
# spec.yaml --scheduler tcp://...`, here as `python -m polypwfs` so that it is the one of this
# notebook's environment) into a new folder, and kill it (SIGKILL: no chance to clean up) once
# its first case is on disk. Each case file is written atomically, so what is there is
# complete.

# %%
cmd = [sys.executable, "-m", "polypwfs", "sweep", "spec.yaml", "--out", "sweep-killed", "--scheduler", address,
       "--cache", "sweep-local/cache"]
driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
cases = Path("sweep-killed/cases")
while driver.poll() is None and not (cases.is_dir() and any(cases.glob("*.nc"))):
    time.sleep(0.05)
driver.send_signal(signal.SIGKILL)
driver.wait()
print("cases on disk after the kill:", sorted(p.name for p in cases.glob("*.nc")))

# %% [markdown]
# Running it again, from Python with the scheduler's address, computes only the missing cases
# (`resumed` counts the others). Every case has its own seed, fixed by the spec, and the
# pyramid's FFT library and thread count are fixed too, so the results do not depend on where,
# in which order or in how many goes the cases ran: they equal the LocalCluster's bit for bit.

# %%
resumed = run_sweep("spec.yaml", "sweep-killed", scheduler=address, cache="sweep-local/cache")
summary = json.loads(resumed.attrs["summary"])
print({k: summary[k] for k in ("cases", "resumed", "computed", "failed", "calibrations")})
print("bit-identical to the LocalCluster sweep:", bool((resumed["strehl_k"] == local["strehl_k"]).all()))

worker.terminate()
scheduler.terminate()
worker.wait()
scheduler.wait()

# %% [markdown]
# ## Plotting from results.nc
#
# `results.nc` holds one variable per output, with one dimension per axis of the spec (the
# dotted key with `_` for `.`) and one for the repeats (`repeats: N` in the spec draws N
# turbulence realisations per grid point; here one), so xarray selects and plots by name.

# %%
results = xr.open_dataset("sweep-local/results.nc").isel(repeat=0)
print(results["strehl_k"])
print(results["psd"].dims)

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.6))
bands_dim, r0_dim = "pyramid_bands", "atmosphere_r0"
for bands in results[bands_dim].values:
    curve = results["strehl_k"].sel({bands_dim: bands})
    ax0.plot(curve[r0_dim] * 100, curve, "o-", label=f"bands {bands}")
ax0.set_xlabel("r0 at 500 nm [cm]")
ax0.set_ylabel("K-band Strehl")
ax0.legend()
psd = results["psd"].sel({r0_dim: 0.08})
for bands in results[bands_dim].values:
    p = psd.sel({bands_dim: bands})
    ax1.loglog(p[p.dims[-1]][1:], p[1:], label=f"bands {bands}")
ax1.set_xlabel("spatial frequency [cycles/m]")
ax1.set_ylabel("residual PSD at r0 = 8 cm [m² m²]")
ax1.legend()
plt.tight_layout()
plt.show()
