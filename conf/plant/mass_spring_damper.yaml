# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=mass_spring_damper --cfg job
name: mass_spring_damper
description: "Ch. 2 mass-spring-damper: true plant (2.36), user model (2.37), input [force, sample period tau]"
