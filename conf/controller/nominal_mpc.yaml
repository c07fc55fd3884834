# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=nominal_mpc --cfg job
name: nominal_mpc
description: "Certainty-equivalence MPC on the nominal model (no tube, no learning); oracle=true uses the true theta"
