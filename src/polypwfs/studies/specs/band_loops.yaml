# Single-band Z, single-band H and polychromatic Z+Y+J+H loops at r0 = 8 and 16 cm (issue #2):
# the paper's system, noise-free, no optical-gain compensation. One calibration per band set;
# every case on the same turbulence (r0 only rescales it).
name: band_loops
base: keck2-paper
set: {optical_gain.tracking: false, optical_gain.compensation: false}
grid:
  pyramid.bands: [[Z], [H], [Z, Y, J, H]]
  atmosphere.r0: [8 cm, 16 cm]
same_turbulence: [pyramid.bands, atmosphere.r0]
