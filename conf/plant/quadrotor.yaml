# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=quadrotor --cfg job
name: quadrotor
description: "Direct architecture: one MPC over the 12-state Crazyflie and its 4 rotor thrusts, nonlinear RK4 truth"
