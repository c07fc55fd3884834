name: quadrotor
description: "Direct architecture: one MPC over the 12-state Crazyflie and its 4 rotor thrusts (spec E.4), nonlinear RK4 truth"
dt: 0.1                 # MPC period [s]
h: 0.001                # RK4 step of the truth [s]
g: 9.81
mass: 0.032             # true mass [kg]
mass_prior: [0.027, 0.037]
discretization: zoh     # zoh (exact) | euler (the flight code's)
a_max: 0.384            # disturbance acceleration bound per axis [m/s^2]
w_margin: 0.1           # W: + linearisation error on the translational rows [m/s^2]
w_angle_rate: 0.02      # unmodelled angle rate [rad/s]: W on the angle rows = w_angle_rate * dt (0.002 rad at 10 Hz)
w_rate_accel: 0.5       # unmodelled angular acceleration [rad/s^2]: W on the rate rows = w_rate_accel * dt (0.05 rad/s at 10 Hz)
disturbance: uniform    # uniform | vertex | none (acceleration per axis)
disturbance_axes: z     # z: a_max on the vertical axis only (the flight code's W) | xyz: on every axis
motor_tau: null         # first-order motor lag [s]; null: ideal motors
xy_max: 0.7
z_ref: 0.8
z_min: 0.1
z_max: 1.5
v_max: 10.0
angle_max: 1.5707963
rotor_thrust_max: 0.1597
position0: [0.1, -0.1, 0.6]
yaw0: 0.0
noise: false
cost:
  Q: [0.9, 0.9, 1.0, 0.3, 0.3, 0.3, 0.05, 0.05, 0.1, 0.02, 0.02, 0.02]
  R: [0.4, 0.4, 0.4, 0.4]
