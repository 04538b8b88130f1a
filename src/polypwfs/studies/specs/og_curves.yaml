# The paper's OG figures (H4): optical gains vs KL mode for Z, Y, J, H at r0 = 8 and 16 cm,
# convolutional model with the fitting-error PSF of the 500 controlled modes, on the paper's
# system (keck2-paper). Two sensors: one modulation angle (3 lambda/D at Z, the engine's) and
# 3 lambda/D at every band centre. No closed loop, no calibration.
name: og_curves
base: keck2-paper
set: {pyramid.bands: [Z, Y, J, H], pyramid.wavelengths_per_band: 1}
task: polypwfs.studies.og_curves:og_curves_task
grid:
  task.modulation: [fixed_angle, per_wavelength]
