# The paper's flux figure (H1) and the count rates of Sec. "Wavefront Sensor Band" (H2): photometry
# only (no loop, no calibration), so the ci size is the same protocol as the full size. The types
# are the paper's A0, G, K and M, with the K and M classes each at their early and late ends.
name: flux_gain
base: keck2-paper
task: polypwfs.studies.flux_gain:flux_task
grid:
  task.spectral_type: [A0V, G2V, K0V, K5V, M0V, M5V]
