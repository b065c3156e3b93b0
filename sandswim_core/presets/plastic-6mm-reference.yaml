# Reference RFT medium (CONTRACT §6): 6 mm plastic spheres, robot top 4 cm below the surface.
# Forces per unit body length (N/m), rate independent, opposing the element's motion:
#   F_perp = C_S*sin(beta_0) + C_F*sin(psi);  F_par = C_F*cos(psi) + C_L*(1 - sin(psi))
#   tan(beta_0) = cot_gamma0 * sin(psi)
name: plastic-6mm-reference
model: rft
depth: 0.04          # m, depth at which the coefficients hold
C_S: 34.4            # N/m
C_F: 16.5            # N/m
C_L: 0.0             # N/m
cot_gamma0: 1.93     # dimensionless
source: >-
  CONTRACT §6: broadside drag of one 0.0686 m segment = 3.2 N (seed's drag measurement at 4 cm);
  shape of the law gives eta ~= 0.55 for a smooth infinite body at A/lambda = 0.2.
