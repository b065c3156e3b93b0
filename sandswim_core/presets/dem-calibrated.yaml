# RFT medium fitted to DEM drag tests (issue 5): `sandswim calibrate drag --save-bed bed.npz --out out/drag`
# (2026-12-18, default bed: poured and levelled 0.30 x 0.24 m, 0.11 m deep; a segment-sized block
# 0.0686 x 0.028 x 0.054 m between two guard blocks 0.0343 m long, so that its end faces meet no
# grains, as inside the robot's chain; dragged 0.05 m at 0.25 m/s, its top 0.04 m deep; 7 angles
# plus the block alone broadside, 12 min on 2 cores).
# Mean resistive force per unit length on the middle block, N/m (psi: velocity to block axis):
#   psi  0 deg: F_perp    -0.2, F_par    9.3
#   psi 15 deg: F_perp    47.2, F_par   11.5
#   psi 30 deg: F_perp    59.3, F_par   10.9
#   psi 45 deg: F_perp    64.1, F_par    9.0
#   psi 60 deg: F_perp    69.5, F_par    7.2
#   psi 75 deg: F_perp    73.1, F_par    4.4
#   psi 90 deg: F_perp    76.3, F_par    0.0
# Fit rms 2.3 N/m. Lengthwise drag is 0.12 of broadside (reference law 0.35). With this preset the
# 7-segment robot swims in RFT at eta 0.55, and the same robot swims in the DEM bed itself at
# 0.53-0.54 (docs/dem.md): this preset is RFT's stand-in for our DEM medium, not for the seed's.
# The block alone broadside drags 6.8 N (the seed measured 3.2 N), and the DEM contact constants
# are CONTRACT §9's *unconfirmed* starting values (k = 2e5, G_n = 5, mu_pp 0.1, mu_pb 0.27).
# The drag fit of a block dragged without guards (its end faces pushing grains) gave lengthwise
# drag 0.65 of broadside and eta 0.12: that preset (before 2026-12-18) was wrong.
name: dem-calibrated
model: rft
depth: 0.04          # m
C_S: 64.1943         # N/m
C_F: 13.7462         # N/m
C_L: 0.0             # N/m
cot_gamma0: 2.85     # dimensionless
source: 'sandswim calibrate drag: DEM block drag at 0.25 m/s, guards 0.0343 m, angles
  [0, 15, 30, 45, 60, 75, 90], rms 2.29 N/m'
