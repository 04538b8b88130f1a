name: dispersion
base: keck2-paper
set: {}
grid:
  task.model:
  - smith
  - owens
  - edlen
  - ciddor
  task.zenith_deg:
  - 0.0
  - 15.0
  - 30.0
  - 45.0
  - 60.0
zip: {}
repeats: 1
same_turbulence: []
hooks: {}
save:
- summary
task: polypwfs.studies.dispersion:dispersion_task
threads_per_case: 1
retries: 2
