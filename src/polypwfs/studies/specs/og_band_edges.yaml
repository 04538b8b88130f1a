# The paper's band-edge table (H13): rms over modes of g(band centre) - g(band edge), fitting-error
# PSF, convolutional model, r0 = 8 and 16 cm, the paper's system (200 px, 500 modes). The task
# computes the table for every band set, error kind and mode weighting (output dims) of one sensor
# (one modulation angle, 3 lambda/D at Z, or 3 lambda/D at every wavelength) and one correction
# band of the fitting error (the controlled modes' disc or the DM's square band). No closed loop.
name: og_band_edges
base: keck2-paper
set: {telescope.resolution: 200}
task: og_band_edges
grid:
  task.modulation: [fixed_angle, per_wavelength]
  task.correction: [modes, dm]
