name: poly_weights
base: keck2-paper
set:
  pyramid.bands:
  - Z
  - J
  - H
  pyramid.wavelengths_per_band: 1
  optical_gain.tracking: false
  optical_gain.compensation: false
grid:
  task.photons_per_band:
  - 1000
zip: {}
repeats: 1
same_turbulence: []
hooks: {}
save:
- summary
task: polypwfs.studies.poly_weights:poly_weights_task
threads_per_case: 1
retries: 2
