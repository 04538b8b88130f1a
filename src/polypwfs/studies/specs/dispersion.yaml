# H3: atmospheric dispersion relative to 640 nm on Maunakea (60.5 kPa dry, 275.5 K), Smith (1993) as
# printed in the paper and three standard refractivity formulas, zenith 0-60 deg. Model evaluation
# only (no loop), so the ci size is the same protocol as the full size.
name: dispersion
base: keck2-paper
task: polypwfs.studies.dispersion:dispersion_task
grid:
  task.model: [smith, owens, edlen, ciddor]
  task.zenith_deg: [0.0, 15.0, 30.0, 45.0, 60.0]
