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
grid: {}
zip:
  source.magnitude:
  - null
  - 12.5
  - 12.5
  detector.photon_noise:
  - false
  - true
  - true
  optical_gain.method:
  - lsq
  - lsq
  - tls
repeats: 1
same_turbulence:
- source.magnitude
- detector.photon_noise
- optical_gain.method
hooks:
  og_tracking: true
  step: polypwfs.studies.ratios_noise:settled_compensator
save:
- summary
- og
task: loop
threads_per_case: 1
pyramid_kernel: numpy
retries: 2
