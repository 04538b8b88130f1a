name: case1_bands
base: keck2-paper
set: {}
grid:
  task.lambda0_nm:
  - 410.0
  - 400.0
zip: {}
repeats: 1
same_turbulence: []
hooks: {}
save:
- summary
task: polypwfs.studies.case1_bands:case1_task
threads_per_case: 1
retries: 2
