# A small closed loop that runs in well under two minutes on two cores: the keck2-paper system
# shrunk to a 4 m telescope with the paper's sampling (5 cm pupil pixels, 20 cm subapertures and
# actuator pitch: 80 px pupil, 20 px per pupil image, 21 x 21 actuators, 100 KL modes), four
# colour bands Z, Y, J, H, r0 = 8 cm, 1 s at 500 Hz. The bands are read by the MEC MKID array
# (R = 19 at 410 nm, QE 0.3, 10 us dead time, 5000 counts/pixel/s cap) with photon noise from a
# G2V star of H = 10.2: about 1,400 detected photons per frame in the four bands (0.2-0.35 per
# pixel), the brightest star whose brightest pixel stays under the MEC count-rate cap, so noise
# matters (K-band Strehl 0.74 against 0.77 noise-free) while the tracker still finds r0 within
# 2-3% (CHANGELOG, `polypwfs demo`).
name: demo
seed: 7
telescope:
  diameter: 4 m
  resolution: 80
  pupil: circular
atmosphere:
  r0: 8 cm
  L0: 25 m
  profile: maunakea
  mean_wind_speed: 11 m/s
source:
  spectral_type: G2V
  magnitude: 10.2
  magnitude_band: H
  throughput: 0.4
pyramid:
  bands: [Z, Y, J, H]
  n_pixels: 20
  modulation: 3.0
  samples_per_pixel: 2
  pupil_separation: 4
  signal: intensities
  precision: single
detector:
  kind: mkid
  preset: mec
dm:
  n_actuators: 21
  coupling: 0.35
  n_modes: 100
control:
  frame_rate: 500 Hz
  delay: 2
  gain: 0.5
  calibration_amplitude: 10 nm
optical_gain:
  tracking: true
  compensation: true
  method: lsq
  window: 0.2 s
  update_period: 0.2 s
run:
  duration: 1 s
  settle_time: 0.2 s
  metric_wavelength: 2.2 um
  psf_every: 2
