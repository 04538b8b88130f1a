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
# # MKID photon tables
#
# An MKID array does not read out frames: it reports every photon with its pixel (a resonator
# ID), its arrival time (microsecond ticks) and its measured wavelength, to the energy
# resolution of the detector (R = λ/Δλ ≈ 19 at 410 nm for MEC). The Mazin-lab pipeline
# (`mkidpipeline`) stores these events as HDF5 *photon tables*; polypwfs reads and writes them
# in the pipeline's layout ([MKID detector](../mkid.md)).
#
# This tutorial reads a photon table, looks at the spectrum of each pixel, bins the photons into
# colour-band frames at a fixed frame rate and at a fixed number of photons per frame (a fixed
# signal-to-noise ratio, the paper's adaptive frame rate), and reconstructs the wavefront from
# those frames.
#
# We first write the photon table ourselves, from a short closed loop, with the package's
# writer. With a table from the telescope, start at "Reading a photon table".

# %%
import matplotlib.pyplot as plt
import numpy as np

from polypwfs import bin_photons, build, load_preset, read_photon_table
from polypwfs.simulation.loop import ClosedLoop
from polypwfs.spectral.bands import resolve_bands
from polypwfs.wfs.photons import simulate_photon_file

# %% [markdown]
# ## Writing a photon table from a closed loop
#
# The `demo` system: a 4 m telescope, a pyramid sensing Z, Y, J and H on the MEC MKID array, a
# G2V star of H = 10.2. While the loop runs on its own (frame-mode) measurements,
# `simulate_photon_file` draws an independent event-mode realisation of the same detector-plane
# intensities and streams it to the file: 0.1 s, 50 loop steps at 500 Hz. (`polypwfs mkid
# simulate CONFIG --seconds 0.1 --out photons.h5` does the same from the command line.)

# %%
config = load_preset("demo").updated(**{"dm.n_modes": 50, "optical_gain.tracking": False,
                                        "optical_gain.compensation": False})
system = build(config)
seconds = 0.1
frame_rate = config.control.frame_rate
loop = ClosedLoop(system, int(round(seconds * frame_rate)))


def intensity(t):
    """The detector-plane intensity of the loop's next frame, (n_wavelength, ny, nx)."""
    loop.step()
    return system.sensor.last_intensities


simulate_photon_file("photons.h5", intensity, system.sensor.rates, seconds, frame_rate,
                     system.sensor.detector, np.random.default_rng(1), header={"target": "tutorial star"})
loop_telemetry = loop.result().telemetry  # what the loop itself reconstructed, for comparison

# %% [markdown]
# ## Reading a photon table
#
# `read_photon_table` reads the 1.x layout (2021 on) and the older `ObsFile` layout, checks it
# (sorted rows, wavelengths calibrated, times within the exposure) and returns a `PhotonList`:
# arrays of resonator ID, time and wavelength in the file's own units (µs, nm), the beam map
# (resonator ID → pixel, and the pipeline's pixel flags) and the header.

# %%
photons = read_photon_table("photons.h5")
print(f"{len(photons):,} photons over {photons.exposure} s on a {photons.beammap.shape} array")
print("first photons: resID", photons.resid[:3], "time [us]", photons.time_us[:3], "wavelength [nm]", photons.wavelength_nm[:3])
print({k: photons.header[k] for k in list(photons.header)[:6]})

# %% [markdown]
# ## The spectrum per pixel
#
# `photons.pixel` is the flat pixel index of each photon (`y * nx + x`), so one `bincount` gives
# the image and a 2-D histogram the spectrum of every pixel. The star is a G2V; each band edge
# is blurred by the energy resolution, so some photons of one band are measured in the next
# (the band leakage the detector model includes in the interaction matrices).

# %%
bands = resolve_bands(config.pyramid.bands)
ny, nx = photons.beammap.shape
image = np.bincount(photons.pixel, minlength=ny * nx).reshape(ny, nx)
edges_nm = np.linspace(700, 2000, 66)
spectra = np.stack([np.histogram(photons.wavelength_nm[photons.pixel == p], edges_nm)[0]
                    for p in np.argsort(image.ravel())[::-1][:3]])

fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.8))
im = ax0.imshow(image, origin="lower")
fig.colorbar(im, ax=ax0, label="photons in 0.1 s")
ax0.set_title("the four pupil images (all wavelengths)")
centres = 0.5 * (edges_nm[1:] + edges_nm[:-1])
for k, spectrum in enumerate(spectra):
    ax1.step(centres, spectrum, where="mid", label=f"pixel {k + 1} of the brightest")
lit = (image > 0.2 * image.max()).ravel()  # the pixels of the four pupil images
in_pupil = lit[photons.pixel]
ax1.hist(photons.wavelength_nm[in_pupil], edges_nm, histtype="step", color="k",
         weights=np.full(int(in_pupil.sum()), 1 / lit.sum()), label=f"mean of the {lit.sum()} pupil pixels")
for band in bands:
    ax1.axvspan(band.start_m * 1e9, band.end_m * 1e9, alpha=0.12)
    ax1.text(band.centre_m * 1e9, ax1.get_ylim()[1] * 0.9, band.name, ha="center")
ax1.set_xlabel("measured wavelength [nm]")
ax1.set_ylabel("photons per bin")
ax1.legend(fontsize=8, loc="center right")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## Colour-band frames at a fixed frame rate
#
# `bin_photons` sorts every photon into its band (by its measured wavelength) and its frame. At
# a fixed rate, frame k covers [k, k + 1) / frame_rate. Nothing is dropped silently: photons of
# flagged pixels, outside every band or outside the frames are counted in the attributes.

# %%
frames = bin_photons(photons, bands, frame_rate=500.0)
print(frames["counts"].dims, frames["counts"].shape)
print({k: frames.attrs[k] for k in ("n_photons", "n_binned", "n_out_of_band", "n_flagged_pixels", "n_outside_frames")})
photons_per_frame = frames["counts"].sum(("y", "x"))
print("photons per frame and band (mean):", dict(zip(frames["band"].values, photons_per_frame.mean("time").values.round(1))))

fig, axes = plt.subplots(1, len(bands), figsize=(12, 3))
for ax, band in zip(axes, frames["band"].values):
    ax.imshow(frames["counts"].sel(band=band).sum("time"), origin="lower")
    ax.set_title(f"{band}: sum of {frames.sizes['time']} frames")
    ax.axis("off")
plt.show()

# %% [markdown]
# ## Frames at a fixed signal-to-noise ratio
#
# With `snr_photons=N`, a frame closes as soon as it has received N in-band photons: every
# frame has the same photon noise, and the frame duration follows the flux (the adaptive frame
# rate of the paper, Sec. 2.1). Here N is the mean count of a 2 ms frame, so the durations
# scatter around 2 ms with the photon statistics and the turbulence.

# %%
n_photons = int(photons_per_frame.sum("band").mean())
snr_frames = bin_photons(photons, bands, snr_photons=n_photons)
durations_ms = (snr_frames["time_stop"] - snr_frames["time"]).values * 1e3
print(f"{snr_frames.sizes['time']} frames of {n_photons} photons; duration {durations_ms.mean():.2f} "
      f"± {durations_ms.std():.2f} ms")

fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(snr_frames["time"] * 1e3, durations_ms, "o-")
ax.set_xlabel("frame start [ms]")
ax.set_ylabel("frame duration [ms]")
plt.show()

# %% [markdown]
# ## Reconstructing from the frames
#
# The band frames go through the pyramid's signal (normalised by each frame's flux, so frames of
# any duration are comparable) and the per-band reconstructors of the system: c_b = R_b s_b, in
# metres of OPD on each KL mode. The loop ran on its own, independent realisation of the same
# intensities, so the two reconstructions of the low-order modes must follow the same
# turbulence, each with its own photon noise.

# %%
counts = frames["counts"].values.astype(float)                  # (time, band, ny, nx)
signals = system.sensor.signal.compute(counts)                  # (time, band, n_signal)
c_band = np.einsum("bms,tbs->tbm", system.reconstructor, signals)  # (time, band, mode) [m]

fig, axes = plt.subplots(1, 2, figsize=(11, 3.2), sharex=True)
t_ms = frames["time"].values * 1e3
for ax, mode in zip(axes, (0, 1)):
    ax.plot(t_ms, c_band[:, -1, mode] * 1e9, "o-", ms=3, label="from the photon table (H)")
    ax.plot(loop_telemetry["time"] * 1e3, loop_telemetry["c_band"][:, -1, mode] * 1e9, label="the loop's own (H)")
    ax.set_title(f"KL mode {mode} (tip/tilt)")
    ax.set_xlabel("time [ms]")
axes[0].set_ylabel("modal coefficient [nm rms]")
axes[0].legend(fontsize=8)
plt.tight_layout()
plt.show()

n = min(len(t_ms), loop_telemetry.sizes["time"])
r = np.corrcoef(c_band[:n, -1, :2].ravel(), loop_telemetry["c_band"].values[:n, -1, :2].ravel())[0, 1]
print(f"correlation of the tip/tilt reconstructions: {r:.2f}")

# %% [markdown]
# From the command line, `polypwfs mkid bin photons.h5 --bands Z,Y,J,H --frame-rate 500 --out
# frames.nc` (or `--snr-photons N`) writes the same frames as NetCDF (see the
# [command line](../cli/mkid-bin.md)).
