name: og_tracking
base: keck2-paper
set:
  optical_gain.method: lsq
  optical_gain.window: 0.5 s
  optical_gain.update_period: 0.1 s
grid:
  atmosphere.r0:
  - 8 cm
  - 16 cm
  optical_gain.compensation:
  - false
  - true
zip:
  pyramid.colour_case:
  - 2
  - 4
  - 3
  - 5
  - 1
  - 2
  - 4
  - 2
  - 4
  - 2
  - 4
  control.frame_rate:
  - 500 Hz
  - 500 Hz
  - 500 Hz
  - 500 Hz
  - 500 Hz
  - 250 Hz
  - 250 Hz
  - 100 Hz
  - 100 Hz
  - 1000 Hz
  - 1000 Hz
repeats: 1
same_turbulence:
- pyramid.colour_case
- optical_gain.compensation
- control.frame_rate
- atmosphere.r0
hooks:
  og_tracking: true
save:
- summary
task: loop
threads_per_case: 1
retries: 2
