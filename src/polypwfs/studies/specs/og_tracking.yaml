# Closed-loop optical-gain tracking, colour cases 2 (Z, Y, J, H) and 4 (Z, Y) (issue #4): LSQ
# ratios, r0 fitted on the OG look-up table; each case with compensation off and on, on identical
# turbulence. 500 Hz at r0 = 8 and 16 cm, 250 Hz at 8 cm.
name: og_tracking
base: keck2-paper
set: {optical_gain.method: lsq, optical_gain.window: 0.5 s, optical_gain.update_period: 0.1 s}
hooks: {og_tracking: true}
grid:
  pyramid.colour_case: [2, 4]
  optical_gain.compensation: [false, true]
zip:
  control.frame_rate: [500 Hz, 500 Hz, 250 Hz]
  atmosphere.r0: [8 cm, 16 cm, 8 cm]
same_turbulence: [pyramid.colour_case, optical_gain.compensation, control.frame_rate, atmosphere.r0]
