# H14: the paper's Case-1 bands (R0 = 19, 800-1800 nm) from the MKID resolution, with R0 quoted at
# 410 nm (the package's convention) and at 400 nm. Band arithmetic only, so the ci size is the same
# protocol as the full size.
name: case1_bands
base: keck2-paper
task: polypwfs.studies.case1_bands:case1_task
grid:
  task.lambda0_nm: [410.0, 400.0]
