# RFT medium fitted to DEM drag tests (issue 5): `sandswim calibrate drag --out out/drag`
# (2026-12-14, default bed: poured and levelled 0.30 x 0.16 m, 0.11 m deep; a segment-sized block
# 0.0686 x 0.028 x 0.054 m dragged 0.05 m at 0.25 m/s, its top 0.04 m deep; 4 angles in 2 min 40 s).
# Mean resistive force per unit length, N/m (psi: velocity to block axis):
#   psi  0 deg: F_perp    -1.6, F_par   65.4
#   psi 30 deg: F_perp    71.2, F_par   56.4
#   psi 60 deg: F_perp    94.2, F_par   37.9
#   psi 90 deg: F_perp   101.0, F_par   -0.1
# CAUTION: the DEM contact constants are CONTRACT §9's *unconfirmed* starting values (k = 2e5,
# G_n = 5, mu_pp 0.1, mu_pb 0.27), not yet fitted by the impact test (`sandswim calibrate impact
# --measured accel.csv` needs a measured trace). Broadside drag of one segment comes out
# 6.9 N (seed's measurement 3.2 N) and lengthwise drag is 0.65 of broadside (reference law 0.35);
# cot_gamma0 sits at the fit's grid bound (5), so it is not determined by these 4 angles.
# With this preset the 7-segment robot swims at eta 0.12 (reference preset 0.34, seed robot
# 0.34): the medium is too frictional along the body. Refit after the impact calibration.
name: dem-calibrated
model: rft
depth: 0.04
C_S: 37.2944
C_F: 67.0634
C_L: 0.0
cot_gamma0: 5.0
source: 'sandswim calibrate drag: DEM block drag at 0.25 m/s, angles [0, 30, 60, 90],
  rms 2.33 N/m'
