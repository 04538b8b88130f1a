name: og_curves
base: keck2-paper
set:
  pyramid.bands:
  - Z
  - Y
  - J
  - H
  pyramid.wavelengths_per_band: 1
grid:
  task.modulation:
  - fixed_angle
  - per_wavelength
zip: {}
repeats: 1
same_turbulence: []
hooks: {}
save:
- summary
task: polypwfs.studies.og_curves:og_curves_task
threads_per_case: 1
retries: 2
