# DEM medium: the standard bed of CONTRACT §9 (6 mm plastic spheres, Hertz contacts with
# tangential history). Read by sim_node.dem.params.DemParams.from_preset().
# k, G_n, mu_pp, mu_pb are *unconfirmed* starting values (CONTRACT §9, REFERENCE.md): the
# impact test (`sandswim calibrate impact`) is what fits k and G_n to a measured trace.
name: dem-plastic-6mm
model: dem
diameter: 0.00587          # m, mean sphere diameter
size_ratios: [0.95, 1.05]  # bi-disperse: half the spheres 0.95x, half 1.05x the mean diameter
density: 1060.0            # kg/m^3
k: 2.0e5                   # N/m^1.5, Hertz normal stiffness: F_n = k*delta^1.5 - G_n*v_n*delta^0.5
G_n: 5.0                   # kg/(s m^0.5), normal damping
mu_pp: 0.1                 # particle-particle Coulomb friction
mu_pb: 0.27                # body-particle Coulomb friction (robot segments, impact ball)
mu_pw: 0.27                # particle-wall friction (container walls; same value as body, unconfirmed)
kt_ratio: 0.8235           # tangential stiffness / normal tangent stiffness (Mindlin 2(1-nu)/(2-nu), nu=0.3)
Gt_ratio: 1.0              # tangential damping coefficient / G_n
dt: 1.0e-5                 # s, time step (checked against the Hertz contact time)
skin: 0.0006               # m, neighbour-list skin (~0.1 diameter); rebuild when a sphere moves skin/2
gravity: 9.81              # m/s^2
container: [0.18, 0.18]    # m, box x, y of the standard bed (floor + 4 walls, open top)
source: >-
  CONTRACT §9 standard bed; contact parameters are starting values awaiting the impact-test
  calibration (seed paper: fitted to an aluminium ball dropped at 0.5-3 m/s).
