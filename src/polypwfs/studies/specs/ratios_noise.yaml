# OG ratios with photon noise (H10, paper Sec. 5.5): the keck2-limiting-magnitude system (G2V,
# H = 12.5, r0 = 8 cm, case 2 bands Z, Y, J, H, 500 Hz, ideal photon counter) with the tracker on
# and compensation off (track only: the two noisy runs are the same loop), LSQ without noise, LSQ
# and TLS with noise. The window (the whole run, 15,100 frames: 8 blocks of 1,887) holds the
# 15,000 tracked frames, so the ratios recorded every 0.2 s are cumulative from the end of the 0.2 s settling (the step factory keeps
# the settling frames out of the tracker): the update at 1.2 s is the 1 s estimate, at 30.2 s the
# 30 s one. 3 runs x 15,100 frames.
name: ratios_noise
base: keck2-limiting-magnitude
set:
  optical_gain.compensation: false
  optical_gain.source: tracker
  optical_gain.window: 30.2 s
  optical_gain.update_period: 0.2 s
  optical_gain.truth_frames: 1000
  run.duration: 30.2 s
  run.settle_time: 0.2 s
hooks: {og_tracking: true, step: "polypwfs.studies.ratios_noise:settled_compensator"}
zip:
  source.magnitude: [null, 12.5, 12.5]
  detector.photon_noise: [false, true, true]
  optical_gain.method: [lsq, lsq, tls]
same_turbulence: [source.magnitude, detector.photon_noise, optical_gain.method]
save: [summary, og]
