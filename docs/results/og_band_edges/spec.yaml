name: og_band_edges
base: keck2-paper
set:
  telescope.resolution: 200
grid:
  task.modulation:
  - fixed_angle
  - per_wavelength
  task.correction:
  - modes
  - dm
zip: {}
repeats: 1
same_turbulence: []
hooks: {}
save:
- summary
task: og_band_edges
threads_per_case: 1
retries: 2
