# og_curves on the small demo system (80 px pupil, 100 KL modes; the test suite runs it).
name: og_curves
base: demo
set: {pyramid.bands: [Z, Y, J, H], pyramid.wavelengths_per_band: 1, source.magnitude: null, detector.kind: ideal}
task: polypwfs.studies.og_curves:og_curves_task
grid:
  task.modulation: [fixed_angle, per_wavelength]
