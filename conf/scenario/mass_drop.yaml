# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run scenario=mass_drop --cfg job
name: mass_drop
description: "Unknown package mass; optional release at `at` seconds (mass drops by package_mass)"
