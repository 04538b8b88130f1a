# The photon-noise study of Magniez et al. Sec. 5.6 ("Polychromatic performance improvements",
# Fig. SRvH): the keck2-paper system on a G2V star with photon noise, the magnitude given in H.
# The modulation is 3 lambda/D *at Z* for every sensor (pyramid.modulation_wavelength), so a
# single-band H sensor (pyramid.bands: [H]) modulates by the same angle; 500 Hz. On every
# optical-gain update (optical_gain.update_period) the four control updates run: (i) 1/g per band,
# (ii) the noise propagation with the current gains, (iii) noise-optimal band weights, (iv)
# Gendron & Lena modal gains. The optical gains come, as in the paper, from the closed-loop PSF of
# the last 200 frames (optical_gain.source: psf), which works for the single-band sensors too;
# set optical_gain.source: tracker with tracking: true for the polychromatic on-sky method.
# Sweep source.magnitude (e.g. 8 to 14) for the limiting magnitude; the paper's noisy example is
# H = 12.5.
name: keck2-limiting-magnitude
seed: 1
telescope:
  diameter: 10 m
  resolution: 200
  pupil: circular
atmosphere:
  r0: 8 cm
  L0: 25 m
  profile: maunakea
  mean_wind_speed: 11 m/s
source:
  spectral_type: G2V
  magnitude: 12.5
  magnitude_band: H
  throughput: 0.4
pyramid:
  bands: [Z, Y, J, H]
  n_pixels: 50
  modulation: 3.0
  modulation_wavelength: 0.8817 um   # the Z band's centre
  samples_per_pixel: 2
  pupil_separation: 4
  signal: intensities
  precision: single
detector:
  kind: ideal
  photon_noise: true
dm:
  n_actuators: 51
  coupling: 0.35
  n_modes: 500
control:
  frame_rate: 500 Hz
  delay: 2
  gain: 0.4
  calibration_amplitude: 10 nm
  optimise_gains: true
optical_gain:
  tracking: false
  compensation: true
  source: psf
  method: tls
  truth_frames: 200
  window: 0.5 s
  update_period: 0.5 s
  optimise_weights: true
run:
  duration: 4 s
  settle_time: 0.2 s
  metric_wavelength: 2.2 um
  psf_every: 5
