# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=quadrotor_altitude --cfg job
name: quadrotor_altitude
description: "Decoupled quadrotor altitude loop: x=(z, z_dot), u=collective thrust, theta=1/m (Crazyflie; docs/design-notes.md)"
