# limiting_magnitude at ci size (the test suite runs it): the same protocol on the demo optics
# (4 m, 20 cm subapertures and actuator pitch as the paper: per-subaperture flux, hence noise,
# is that of the 10 m system at the same magnitude), one wavelength per band, 100 modes, 0.5 s
# runs with updates every 0.05 s (step iv from 0.2 s, where the metrics start); only the
# claim's panel (r0 = 8 cm, compensated), at magnitudes where the three curves cross the
# limiting level (Z between 10.5 and 12.5, H between 12.5 and 13.5, Z+Y+J+H between 13.5 and
# 14.5), with H = 10.5 and 12.5 for residual_psd: 12 runs.
name: limiting_magnitude
base: keck2-limiting-magnitude
set: {telescope.diameter: 4 m, telescope.resolution: 80, pyramid.n_pixels: 20, dm.n_actuators: 21, dm.n_modes: 100,
      pyramid.wavelengths_per_band: 1, optical_gain.method: tls, optical_gain.window: 0.2 s, optical_gain.update_period: 0.05 s,
      optical_gain.truth_frames: 100, optical_gain.r0_points: 9, run.duration: 0.5 s, run.settle_time: 0.2 s}
grid:
  optical_gain.compensation: [true]
  atmosphere.r0: [8 cm]
  source.magnitude: [10.5, 12.5, 13.5, 14.5]
zip:
  pyramid.bands: [[Z, Y, J, H], [H], [Z]]
  optical_gain.source: [tracker, psf, psf]
  optical_gain.tracking: [true, false, false]
same_turbulence: [optical_gain.compensation, atmosphere.r0, source.magnitude, pyramid.bands, optical_gain.source, optical_gain.tracking]
save: [summary, psd]
