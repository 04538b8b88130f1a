# og_band_edges on a small system (4 m, 48 px pupil, 12 px per pupil image, 17 x 17 actuators,
# 40 modes: a 0.56 m correction pitch); the same protocol and variant axes as the full spec.
name: og_band_edges
base: keck2-paper
set:
  telescope.diameter: 4 m
  telescope.resolution: 48
  pyramid.n_pixels: 12
  dm.n_actuators: 17
  dm.n_modes: 40
task: og_band_edges
grid:
  task.modulation: [fixed_angle, per_wavelength]
  task.correction: [modes, dm]
