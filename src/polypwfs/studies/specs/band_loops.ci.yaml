# band_loops on the small demo system (the test suite runs it).
name: band_loops
base: demo
set: {source.magnitude: null, detector.kind: ideal, optical_gain.tracking: false, optical_gain.compensation: false, run.duration: 0.3 s, run.settle_time: 0.1 s}
grid:
  pyramid.bands: [[Z], [H], [Z, Y, J, H]]
  atmosphere.r0: [8 cm, 16 cm]
same_turbulence: [pyramid.bands, atmosphere.r0]
