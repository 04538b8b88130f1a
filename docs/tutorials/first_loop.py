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
# # A first polychromatic loop
#
# This tutorial runs a closed AO loop with a pyramid wavefront sensor read by an MKID array in
# four colour bands at once (Z, Y, J, H), looks at the K-band Strehl, the long-exposure PSF and
# the residual phase PSD, and then changes the bands to compare with a classical single-band
# H sensor on the same turbulence.
#
# Everything you need is `pip install polypwfs`. The run is small (a 4 m telescope, 50 KL
# modes, 0.3 s of loop at 500 Hz) so that it finishes in about a minute on a laptop.

# %%
import matplotlib.pyplot as plt
import numpy as np

import polypwfs
from polypwfs import build, load_preset, run
from polypwfs.plots import plot_psd, plot_psf

print("polypwfs", polypwfs.__version__)

# %% [markdown]
# ## A configuration from a preset
#
# A configuration is a validated `SystemConfig`. The presets are `keck2-paper` (the paper's
# 10 m system), `keck2-limiting-magnitude` and `demo` (a small 4 m system). `updated` changes
# fields by their dotted names and validates again; quantities take units (`"0.3 s"`,
# `"8 cm"`). We shorten the run and use 50 modes, and switch optical-gain tracking off for
# now (the other tutorials are about it).

# %%
config = load_preset("demo").updated(**{
    "run.duration": "0.3 s",
    "run.settle_time": "0.1 s",     # excluded from the long-exposure PSF and Strehl
    "dm.n_modes": 50,
    "optical_gain.tracking": False,
    "optical_gain.compensation": False,
})
print(config.telescope)
print(config.atmosphere.r0, "m at 500 nm;", config.pyramid.bands, "bands;", config.detector.kind, "detector")
print(config.source)

# %% [markdown]
# A field outside its range, or a quantity in the wrong unit, is refused with one line that
# names the field:

# %%
try:
    config.updated(**{"control.frame_rate": "5 km"})
except ValueError as error:
    print(error)

# %% [markdown]
# ## Build and run
#
# `build` makes the pupil, the atmosphere, the DM and its KL basis, the pyramid (all sensing
# wavelengths and modulation points propagate in one batched call), the MKID detector and one
# interaction matrix and reconstructor per colour band. `run` closes the loop and returns the
# telemetry (an xarray Dataset), a summary, the long-exposure PSF and the residual PSD.

# %%
system = build(config)
print("bands:", system.band_names, "| modes:", system.n_modes)
result = run(system)
print({k: result.summary[k] for k in ("strehl_k", "residual_rms_nm", "frames", "frames_per_s")})

# %% [markdown]
# The telemetry keeps, per frame, the per-band modal reconstructions `c_band` (time, band, mode),
# their combination `c_poly`, the DM commands, the residual rms and the instantaneous Strehl,
# with units in each variable's attributes:

# %%
tel = result.telemetry
print(tel)
print(tel["c_band"].attrs)

# %% [markdown]
# ## Strehl, PSF and PSD

# %%
fig, ax = plt.subplots(figsize=(6, 3))
tel["strehl_k"].plot(ax=ax)
ax.axvline(config.run.settle_time, color="k", ls=":", label="settle time")
ax.set_ylabel("instantaneous K-band Strehl")
ax.legend()
plt.show()

# %%
fig = plot_psf({"Z, Y, J, H": result.psf}, result.psf_sampling)
plt.show()

# %% [markdown]
# The residual PSD is radially averaged, in m² per (cycle/m)², against the spatial frequency in
# cycles per metre. The DM corrects up to its cut-off, half the inverse of the actuator pitch.

# %%
pitch = config.telescope.diameter / (config.dm.n_actuators - 1)
fig = plot_psd({"Z, Y, J, H": (result.psd_frequency, result.psd)}, cutoff=1 / (2 * pitch))
plt.show()

# %% [markdown]
# ## Change the bands and compare
#
# The same system with a single H-band sensor: only the bands change, the turbulence and the
# seed stay the same, so the difference is the sensor's. Changing the bands changes the
# interaction matrices, so the system is built again.

# %%
results = {"Z, Y, J, H": result}
for label, bands in {"H": ["H"]}.items():
    results[label] = run(build(config.updated(**{"pyramid.bands": bands})))

for label, r in results.items():
    print(f"{label:>10}: Strehl(K) = {r.summary['strehl_k']:.3f}, residual = {r.summary['residual_rms_nm']:.0f} nm rms")

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
for label, r in results.items():
    r.telemetry["residual_rms_nm"].plot(ax=axes[0], label=label)
    axes[1].loglog(r.psd_frequency[1:], r.psd[1:], label=label)
axes[0].set_ylabel("residual rms [nm]")
axes[0].set_ylim(0, 600)
axes[1].set_xlabel("spatial frequency [cycles/m]")
axes[1].set_ylabel("residual PSD [m² m²]")
for ax in axes:
    ax.legend()
plt.tight_layout()
plt.show()

# %% [markdown]
# ## Next
#
# * A YAML file does the same as `updated`: `preset: demo` followed by the fields to change, run
#   with `polypwfs run my.yaml --out run-out` (see the [command line](../cli/run.md)).
# * [Optical gains on recorded telemetry](telemetry_optical_gains.ipynb) tracks the optical gains
#   from the per-band reconstructions this loop recorded.
