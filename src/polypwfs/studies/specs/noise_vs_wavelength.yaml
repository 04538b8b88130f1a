# The paper's Fig. noiProp (H5): total propagated photon noise of a monochromatic PWFS vs
# wavelength, 0.8-1.8 um in 11 steps, 1000 photons per frame at every wavelength, r0 = inf
# (diffraction-limited), 16, 8 and 5 cm (LUT optical gains applied to the IM). The paper's
# system (keck2-paper, 500 KL modes), noise-free calibration through the ideal detector; the
# modulation is one angle, 3 lambda/D at the Z-band centre (881.7 nm) for every wavelength.
# One calibration per wavelength: each case is one sensor (docs/studies.md).
name: noise_vs_wavelength
base: keck2-paper
set: {pyramid.modulation_wavelength: 881.7 nm, optical_gain.tracking: false, optical_gain.compensation: false}
task: polypwfs.studies.noise_vs_wavelength:noise_task
grid:
  task.wavelength_nm: [800, 900, 1000, 1100, 1200, 1300, 1400, 1500, 1600, 1700, 1800]
