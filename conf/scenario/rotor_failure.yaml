# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run scenario=rotor_failure --cfg job
name: rotor_failure
description: "Rotor `rotor` (1..4) drops to `efficiency` at `at` s; theta = eps_r (direct) or eps_bar/m (decoupled)"
