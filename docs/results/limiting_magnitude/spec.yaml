name: limiting_magnitude
base: keck2-limiting-magnitude
set:
  optical_gain.method: tls
  optical_gain.window: 0.5 s
  optical_gain.update_period: 0.2 s
  optical_gain.truth_frames: 200
  run.duration: 4 s
  run.settle_time: 0.8 s
grid:
  optical_gain.compensation:
  - true
  - false
  atmosphere.r0:
  - 8 cm
  - 16 cm
  source.magnitude:
  - 8.0
  - 8.5
  - 9.0
  - 9.5
  - 10.0
  - 10.5
  - 11.0
  - 11.5
  - 12.0
  - 12.5
  - 13.0
  - 13.5
  - 14.0
  - 14.5
  - 15.0
zip:
  pyramid.bands:
  - - Z
    - Y
    - J
    - H
  - - H
  - - Z
  optical_gain.source:
  - tracker
  - psf
  - psf
  optical_gain.tracking:
  - true
  - false
  - false
repeats: 1
same_turbulence:
- optical_gain.compensation
- atmosphere.r0
- source.magnitude
- pyramid.bands
- optical_gain.source
- optical_gain.tracking
hooks: {}
save:
- summary
- psd
task: loop
threads_per_case: 1
pyramid_kernel: numpy
retries: 2
