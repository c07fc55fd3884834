name: quadrotor_altitude
description: "Decoupled quadrotor altitude loop: x=(z, z_dot), u=collective thrust, theta=1/m (Crazyflie, spec E.3/E.4)"
dt: 0.1                 # MPC sampling time [s]
g: 9.81
mass: 0.032             # true mass [kg] (27 g frame + 5 g package)
mass_prior: [0.027, 0.037]
discretization: zoh     # zoh (exact) | euler (the flight code's)
a_max: 0.384            # bound on the vertical disturbance acceleration [m/s^2] -> W
disturbance: uniform    # uniform | vertex | acceleration | none
z_ref: 0.8
z_min: 0.1
z_max: 1.5
vz_max: 10.0
thrust_max: 0.6388      # [N], 4 x 0.1597
x0: [0.4, 0.0]
cost:
  Q: [1.0, 0.3]
  R: [0.4]
