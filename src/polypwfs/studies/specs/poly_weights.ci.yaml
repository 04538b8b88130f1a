# poly_weights on the small demo system (80 px pupil, 100 KL modes; the test suite runs it).
name: poly_weights
base: demo
set: {pyramid.bands: [Z, J, H], pyramid.wavelengths_per_band: 1, source.magnitude: null, detector.kind: ideal, optical_gain.tracking: false, optical_gain.compensation: false}
task: polypwfs.studies.poly_weights:poly_weights_task
grid:
  task.photons_per_band: [1000]
