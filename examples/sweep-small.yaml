# A small sweep (4 cases, 2 calibrations, well under a minute on 2 cores):
#   polypwfs sweep examples/sweep-small.yaml --out sweep-out
# Two sensors (single-band H; polychromatic Z+Y+J+H) x two seeing conditions on the small demo
# system, noise-free, 0.2 s (100 frames) per case; results in sweep-out/results.nc.
name: sweep-small
base: demo
set: {source.magnitude: null, detector.kind: ideal, run.duration: 0.2 s, run.settle_time: 0.05 s, dm.n_modes: 50}
grid:
  pyramid.bands: [[H], [Z, Y, J, H]]
  atmosphere.r0: [8 cm, 16 cm]
hooks: {og_tracking: false, og_compensation: false}
save: [summary, psd]
