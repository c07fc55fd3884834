name: mass_drop
description: "Unknown package mass; optional release at `at` seconds (mass drops by package_mass)"
at: null            # release time [s]; null: no release (default)
package_mass: 0.005 # [kg]
