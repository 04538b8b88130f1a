name: noise_vs_wavelength
base: keck2-paper
set:
  pyramid.modulation_wavelength: 881.7 nm
  optical_gain.tracking: false
  optical_gain.compensation: false
grid:
  task.wavelength_nm:
  - 800
  - 900
  - 1000
  - 1100
  - 1200
  - 1300
  - 1400
  - 1500
  - 1600
  - 1700
  - 1800
zip: {}
repeats: 1
same_turbulence: []
hooks: {}
save:
- summary
task: polypwfs.studies.noise_vs_wavelength:noise_task
threads_per_case: 1
retries: 2
