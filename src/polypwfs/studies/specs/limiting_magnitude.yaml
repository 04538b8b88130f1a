# Limiting magnitude (paper Sec. 5.6, Fig. SRvH; H11) and, from the same runs, the residual PSDs
# (Fig. contrast_8cm; H12, study residual_psd): K-band Strehl vs H magnitude on the paper's
# photon-noise system (keck2-limiting-magnitude: 10 m, 500 KL modes, 500 Hz, 2-frame delay, G2V,
# modulation 3 lambda/D at Z for every sensor, ideal photon counter with photon noise).
# Sensors (zip): Z+Y+J+H (colour case 2) compensated through the tracker (TLS ratios, r0 fitted
# on the OG look-up table), and single-band H and Z compensated through the closed-loop PSF
# (the paper's compensation of its single-band sensors). Grid: compensation on first, r0 = 8 cm
# first, bright first: the cases are submitted in this order, so the claim's panel
# (r0 = 8 cm, compensated) is complete after its first 45 runs.
# Updates every 0.2 s (steps i-iv): step iv needs 4 update periods of pseudo-open-loop telemetry
# and first acts at 0.8 s; the long-exposure metrics start there (run.settle_time).
# 15 magnitudes x 2 r0 x 2 compensation x 3 sensors = 180 runs of 4 s (2000 frames).
name: limiting_magnitude
base: keck2-limiting-magnitude
set: {optical_gain.method: tls, optical_gain.window: 0.5 s, optical_gain.update_period: 0.2 s, optical_gain.truth_frames: 200, run.duration: 4 s, run.settle_time: 0.8 s}
grid:
  optical_gain.compensation: [true, false]
  atmosphere.r0: [8 cm, 16 cm]
  source.magnitude: [8.0, 8.5, 9.0, 9.5, 10.0, 10.5, 11.0, 11.5, 12.0, 12.5, 13.0, 13.5, 14.0, 14.5, 15.0]
zip:
  pyramid.bands: [[Z, Y, J, H], [H], [Z]]
  optical_gain.source: [tracker, psf, psf]
  optical_gain.tracking: [true, false, false]
same_turbulence: [optical_gain.compensation, atmosphere.r0, source.magnitude, pyramid.bands, optical_gain.source, optical_gain.tracking]
save: [summary, psd]
