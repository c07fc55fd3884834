# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run scenario=power_loss --cfg job
name: power_loss
description: "All rotors drop to `efficiency` at `at` s (power delivery); theta = eps/m"
