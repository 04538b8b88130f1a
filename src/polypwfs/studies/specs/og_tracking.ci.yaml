# og_tracking on the small demo system (the test suite runs it).
name: og_tracking
base: demo
set: {source.magnitude: null, detector.kind: ideal, optical_gain.method: lsq, optical_gain.window: 0.2 s, optical_gain.update_period: 0.1 s, run.duration: 0.6 s, run.settle_time: 0.1 s}
hooks: {og_tracking: true}
grid:
  pyramid.colour_case: [2, 4]
  optical_gain.compensation: [false, true]
zip:
  control.frame_rate: [500 Hz, 500 Hz, 250 Hz]
  atmosphere.r0: [8 cm, 16 cm, 8 cm]
same_turbulence: [pyramid.colour_case, optical_gain.compensation, control.frame_rate, atmosphere.r0]
