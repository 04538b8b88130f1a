# og_band_edges with the paper's optics on a 100 px pupil (the same 500 modes and correction band).
name: og_band_edges
base: keck2-paper
set: {telescope.resolution: 100}
task: og_band_edges
grid:
  task.modulation: [fixed_angle, per_wavelength]
