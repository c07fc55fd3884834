# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=control_affine --cfg job
name: control_affine
description: "Your own control-affine plant x+ = x + F(x,u) + G(x,u) th + d from Python callables (ch. 3/4 class)"
F: rlc_cli.plants.examples.brake_F   # dotted path of F(x, u) -> R^n
G: rlc_cli.plants.examples.brake_G   # dotted path of G(x, u) -> R^{n x p}
theta_true: [0.5]
prior_lower: [0.0]
prior_upper: [1.0]
d_max: [0.01]
x_min: [-1.0]
x_max: [3.0]
u_min: [0.0, 0.0]
u_max: [10.0, 10.0]
x0: [1.0]
