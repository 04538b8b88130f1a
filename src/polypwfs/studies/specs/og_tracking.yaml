# Closed-loop optical-gain tracking on the paper's system (H7, H8, H9): noise-free, LSQ ratios,
# r0 fitted on the OG look-up table every 0.1 s over a 0.5 s sliding window; each point with
# compensation off and on, on identical turbulence. All five colour cases at 500 Hz, and the
# frame-rate sweep (100, 250, 500, 1000 Hz) for cases 2 and 4, at r0 = 8 and 16 cm: the zip
# pairs a colour case with a frame rate (11 sensors), crossed with r0 and compensation (44 runs).
# ratio_rms_error: tracked vs true (closed-loop PSF of the last 200 frames) ratios.
name: og_tracking
base: keck2-paper
set: {optical_gain.method: lsq, optical_gain.window: 0.5 s, optical_gain.update_period: 0.1 s}
hooks: {og_tracking: true}
grid:
  atmosphere.r0: [8 cm, 16 cm]
  optical_gain.compensation: [false, true]
zip:
  pyramid.colour_case: [2, 4, 3, 5, 1, 2, 4, 2, 4, 2, 4]
  control.frame_rate: [500 Hz, 500 Hz, 500 Hz, 500 Hz, 500 Hz, 250 Hz, 250 Hz, 100 Hz, 100 Hz, 1000 Hz, 1000 Hz]
same_turbulence: [pyramid.colour_case, optical_gain.compensation, control.frame_rate, atmosphere.r0]
