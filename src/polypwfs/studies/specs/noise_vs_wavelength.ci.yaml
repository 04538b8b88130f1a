# noise_vs_wavelength on the small demo system (80 px pupil, 100 KL modes; the test suite runs it).
name: noise_vs_wavelength
base: demo
set: {pyramid.modulation_wavelength: 881.7 nm, source.magnitude: null, detector.kind: ideal, optical_gain.tracking: false, optical_gain.compensation: false}
task: polypwfs.studies.noise_vs_wavelength:noise_task
grid:
  task.wavelength_nm: [800, 1100, 1400, 1800]
