# ratios_noise on the small demo system (the test suite runs it): ideal photon counter with
# photon noise, a star faint enough on the 4 m telescope for the LSQ bias to show; 0.1 s settling,
# then 1.5 s of tracked data (short reading: the first update with >= 1/30 of it, 0.05 s).
name: ratios_noise
base: demo
set:
  detector.kind: ideal
  optical_gain.compensation: false
  optical_gain.source: tracker
  optical_gain.window: 1.6 s
  optical_gain.update_period: 0.05 s
  optical_gain.truth_frames: 200
  run.duration: 1.6 s
  run.settle_time: 0.1 s
hooks: {og_tracking: true, step: "polypwfs.studies.ratios_noise:settled_compensator"}
zip:
  source.magnitude: [null, 12.5, 12.5]
  detector.photon_noise: [false, true, true]
  optical_gain.method: [lsq, lsq, tls]
same_turbulence: [source.magnitude, detector.photon_noise, optical_gain.method]
save: [summary, og]
