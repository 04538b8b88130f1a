# The paper's band-edge table (H13): rms over modes of g(band centre) - g(band edge), fitting-error
# PSF, convolutional model, r0 = 8 and 16 cm; one modulation angle (3 lambda/D at Z) and 3 lambda/D
# at every wavelength. No closed loop: the task computes the table.
name: og_band_edges
base: keck2-paper
set: {telescope.resolution: 200}
task: og_band_edges
grid:
  task.modulation: [fixed_angle, per_wavelength]
