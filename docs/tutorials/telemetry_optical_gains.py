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
# # Optical gains on recorded telemetry
#
# A polychromatic pyramid reconstructs the same wavefront in several colour bands. Its optical
# gains (the loss of sensitivity of the pyramid in closed loop, which depends on the residual
# turbulence and on the wavelength) make the per-band reconstructions differ: the ratio of the
# reconstruction in band λ to the one in the reference band, per radial order, measures the
# ratio of the optical gains, and fitting those ratios with a look-up table gives r0 and the
# optical gains themselves (paper Sec. 4; [optical-gain tracking](../optical-gain-tracking.md)).
#
# The tracker only needs the modal telemetry, so it runs on an instrument's recordings as well
# as on simulated ones. This tutorial:
#
# 1. takes per-band modal coefficients as **plain numpy arrays**, as an instrument's real-time
#    computer would dump them, and puts them in the telemetry layout of polypwfs;
# 2. estimates the optical-gain ratios with least squares (LSQ) and total least squares (TLS);
# 3. fits r0 with the look-up table.
#
# To have telemetry with a known truth, we record it with a short simulated loop first.

# %%
import matplotlib.pyplot as plt
import numpy as np
import xarray as xr

from polypwfs import OpticalGainTracker, build, load_preset, load_telemetry, run
from polypwfs.io import save_dataset

# %% [markdown]
# ## Recording some telemetry
#
# The `demo` system (4 m, Z Y J H through the MEC MKID array, photon noise from an H = 10.2 star,
# r0 = 8 cm), 50 modes, 0.6 s at 500 Hz. With `optical_gain.tracking` on (and compensation off,
# so the loop itself is not changed) the loop also computes the optical gains of its closed-loop
# PSF over the last `optical_gain.truth_frames` frames (`og_true`, `ratio_true`): the truth we
# compare with.

# %%
config = load_preset("demo").updated(**{
    "run.duration": "0.6 s", "run.settle_time": "0.1 s", "dm.n_modes": 50,
    "optical_gain.tracking": True, "optical_gain.compensation": False,
    "optical_gain.truth_frames": 200,
})
system = build(config)
sim = run(system).telemetry

# %% [markdown]
# An instrument gives you arrays, not a Dataset. Here are the arrays you would have:

# %%
c_band = sim["c_band"].values              # (n_frame, n_band, n_mode): per-band modal reconstructions [m rms OPD]
c_poly = sim["c_poly"].values              # (n_frame, n_mode): the combination the loop applied [m]
photons = sim["photons"].values            # (n_frame, n_band): detected counts per band and frame
noise_variance = sim["noise_variance"].values  # (n_band, n_mode): photon-noise variance of c_band [m²]
band_names = ["Z", "Y", "J", "H"]
band_centres_m = sim["wavelength"].values  # (n_band,) [m]
radial_order = sim["radial_order"].values  # (n_mode,): radial order of each KL mode
frame_rate_hz = 500.0
ratio_true = sim["ratio_true"].values      # (n_band, n_mode): the simulation's truth, unknown on the sky
print(c_band.shape, c_band.dtype, photons.mean(0))

# %% [markdown]
# ## Into the telemetry layout
#
# The layout (`polypwfs.simulation.telemetry`) is an xarray Dataset with named dimensions. Only
# `c_band (time, band, mode)` is required; `c_poly`, `photons` and `noise_variance` (the noise
# variance of each band's reconstruction, from your noise model) improve the estimate when you
# have them. Units are SI (modal coefficients in metres of OPD rms, on modes of
# unit rms); bands sorted by increasing wavelength, the reference band (default) last. The
# radial order of each mode decides how modes are averaged into one ratio per radial order.
#
# If your reconstructions are in radians at each band's wavelength, multiply by λ/2π first; if
# they are in another modal basis, keep the basis but give each mode its radial order.

# %%
n_frame, n_band, n_mode = c_band.shape
telemetry = xr.Dataset(
    {
        "c_band": (("time", "band", "mode"), c_band, {"units": "m", "long_name": "per-band modal coefficients"}),
        "c_poly": (("time", "mode"), c_poly, {"units": "m", "long_name": "polychromatic modal coefficients"}),
        "photons": (("time", "band"), photons, {"units": "counts", "long_name": "detected photon counts per band"}),
        "noise_variance": (("band", "mode"), noise_variance, {"units": "m2", "long_name": "noise variance of c_band"}),
    },
    coords={
        "time": ("time", np.arange(n_frame) / frame_rate_hz, {"units": "s"}),
        "band": ("band", band_names),
        "wavelength": ("band", band_centres_m, {"units": "m"}),
        "mode": ("mode", np.arange(n_mode)),
        "radial_order": ("mode", radial_order),
    },
    attrs={"frame_rate": frame_rate_hz, "frame_rate_units": "Hz", "name": "my instrument, night 1"},
)
save_dataset(telemetry, "my_telemetry.nc")   # atomic write (NetCDF 4 / HDF5)
telemetry = load_telemetry("my_telemetry.nc")  # validates the layout, names the file on error
telemetry

# %% [markdown]
# A file that does not follow the layout is refused with one line naming the problem:

# %%
save_dataset(telemetry.rename(mode="actuator"), "wrong.nc")
try:
    load_telemetry("wrong.nc")
except ValueError as error:
    print(error)

# %% [markdown]
# ## LSQ and TLS ratios
#
# `OpticalGainTracker` is a streaming estimator: feed it one frame at a time (as a real-time
# computer would) and ask for the ratios whenever you like. LSQ, the paper's estimator, regresses
# each band and the reference band on the polychromatic combination `c_poly`; with photon noise
# it is biased, because `c_poly` carries each band's own noise. TLS (Deming regression of each
# band on the reference band) accounts for the noise in both, which it needs to know: here the
# `noise_variance` of the file; without it, the photon counts give an approximation
# ([optical-gain tracking](../optical-gain-tracking.md)).

# %%
c = telemetry["c_band"].values.astype(float)
cp = telemetry["c_poly"].values.astype(float)
ph = telemetry["photons"].values
settle = int(0.1 * frame_rate_hz)  # skip the loop's convergence

trackers = {}
for method in ("lsq", "tls"):
    tracker = OpticalGainTracker(n_band, n_mode, method=method, noise_variance=telemetry["noise_variance"].values)
    for t in range(settle, n_frame):
        tracker.update(c[t], cp[t], ph[t])
    trackers[method] = tracker
    print(method, "frames used:", tracker.frames_used)

# %% [markdown]
# The ratios come per radial order, shape (n_band, n_order); the reference band's are 1. We
# compare them with the truth of the simulation, averaged over each radial order.

# %%
orders = np.unique(radial_order)
truth = np.array([[ratio_true[b, radial_order == n].mean() for n in orders] for b in range(n_band)])

fig, axes = plt.subplots(1, n_band - 1, figsize=(12, 3.2), sharey=True)
for b, ax in enumerate(axes):
    for method, tracker in trackers.items():
        ax.plot(orders[1:], tracker.ratios()[b, 1:], "o-", label=method.upper())
    ax.plot(orders[1:], truth[b, 1:], "k--", label="true (closed-loop PSF)")
    ax.set_title(f"{band_names[b]} / {band_names[-1]}")
    ax.set_xlabel("radial order")
axes[0].set_ylabel("optical-gain ratio")
axes[0].legend()
plt.tight_layout()
plt.show()

for method, tracker in trackers.items():
    err = tracker.ratios()[:-1, 1:] - truth[:-1, 1:]
    print(f"{method}: rms error of the ratios {np.sqrt(np.nanmean(err ** 2)):.3f}")

# %% [markdown]
# ## The r0 fit
#
# The look-up table gives the optical gains of each band and mode against r0, from the
# convolutional model of the pyramid (`polypwfs og-lut` builds it from a configuration and
# writes it as NetCDF and FITS). Fitting the measured ratios to the table's gives r0 and the
# optical gains. The system's table is built once (here on the configuration's r0 grid).

# %%
lut = system.optical_gain_lut()
print(lut["optical_gain"].dims, lut["optical_gain"].shape)

fits = {method: tracker.fit_r0(lut["optical_gain"].isel(mode=slice(0, n_mode))) for method, tracker in trackers.items()}
for method, fit in fits.items():
    print(f"{method}: r0 = {fit.r0 * 100:.1f} cm at 500 nm (simulated: {config.atmosphere.r0 * 100:.0f} cm)"
          f"{', at the edge of the table' if fit.at_edge else ''}")

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.5))
for method, fit in fits.items():
    ax0.semilogx(fit.r0_grid * 100, fit.cost_grid, "o-", label=method.upper())
    ax1.plot(fit.optical_gains[0], label=f"{band_names[0]}, {method.upper()}")
    ax1.plot(fit.optical_gains[-1], label=f"{band_names[-1]}, {method.upper()}")
ax0.axvline(config.atmosphere.r0 * 100, color="k", ls=":", label="simulated r0")
ax0.set_xlabel("r0 at 500 nm [cm]")
ax0.set_ylabel("cost J(r0)")
ax0.legend()
ax1.set_xlabel("mode")
ax1.set_ylabel("optical gain at the fitted r0")
ax1.legend(fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# ## The same from the command line
#
# `polypwfs track` (here `python -m polypwfs track`, the command of this notebook's environment)
# does this on a telemetry file; with `--lut` (a table written by
# `polypwfs og-lut`) it also fits r0. `--window 0.4s` keeps the last 0.4 s, leaving out the
# loop's convergence (without it the whole file is used, the first frames' large residuals
# included, which biases the fit):

# %%
import json
import subprocess
import sys

save_dataset(lut, "lut.nc")
out = subprocess.run([sys.executable, "-m", "polypwfs", "track", "my_telemetry.nc", "--lut", "lut.nc", "--method", "tls",
                      "--window", "0.4s", "--json"], capture_output=True, text=True, check=True)
report = json.loads(out.stdout)
print(f"polypwfs track: r0 = {report['r0_m'] * 100:.1f} cm over the last {report['window_frames']} frames")
