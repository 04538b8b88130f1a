# The paper's Fig. polyRecon (H6): a diffraction-limited polychromatic PWFS with Z, J and H (one
# wavelength each, one modulation angle: 3 lambda/D at Z), 1000 photons per frame in every band;
# photon noise of each band alone, of equal weights and of the noise-optimal weights, through
# the engine's interaction matrices and reconstructors of the paper's system (keck2-paper).
name: poly_weights
base: keck2-paper
set: {pyramid.bands: [Z, J, H], pyramid.wavelengths_per_band: 1, optical_gain.tracking: false, optical_gain.compensation: false}
task: polypwfs.studies.poly_weights:poly_weights_task
grid:
  task.photons_per_band: [1000]
