# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=quadrotor_decoupled --cfg job
name: quadrotor_decoupled
description: "Decoupled architecture on the 12-state Crazyflie: altitude RAMPC (z, z_dot; collective thrust) + x/y/yaw rate-mode LQR at 200 Hz (docs/design-notes.md)"
