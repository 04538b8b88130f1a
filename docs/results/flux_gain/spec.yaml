name: flux_gain
base: keck2-paper
set: {}
grid:
  task.spectral_type:
  - A0V
  - G2V
  - K0V
  - K5V
  - M0V
  - M5V
zip: {}
repeats: 1
same_turbulence: []
hooks: {}
save:
- summary
task: polypwfs.studies.flux_gain:flux_task
threads_per_case: 1
retries: 2
