name: quadrotor_decoupled
description: "Decoupled architecture on the 12-state Crazyflie: altitude RAMPC (z, z_dot; collective thrust) + x/y/yaw rate-mode LQR at 200 Hz (spec E.4)"
dt: 0.1                 # MPC period [s]
loop_dt: 0.005          # inner loop (LQR, rate loop) period [s]
h: 0.001                # RK4 step of the truth [s]
g: 9.81
mass: 0.032             # true mass [kg]
mass_prior: [0.027, 0.037]
discretization: zoh
a_max: 0.384            # vertical disturbance acceleration bound [m/s^2]
w_margin: 0.05          # added to W for the decoupling's tilt/linearisation error [m/s^2]
disturbance: acceleration  # acceleration (held vertical acceleration, uniform in +-a_max) | uniform | vertex | none
z_ref: 0.8
z_min: 0.1
z_max: 1.5
vz_max: 10.0
thrust_max: 0.6388      # [N], 4 x 0.1597
x0: [0.4, 0.0]          # initial (z, z_dot)
position0: [0.1, -0.1]  # initial (x, y) [m]
yaw0: 0.2               # initial yaw [rad]
xy_ref: [0.0, 0.0]
yaw_ref: 0.0
noise: false            # bounded measurement noise (thesis sec. 2.9)
noise_bounds: [0.01, 0.02, 0.0044, 0.02]   # position, velocity, angle, rate half-widths
cost:
  Q: [1.0, 0.3]
  R: [0.4]
