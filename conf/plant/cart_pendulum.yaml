name: cart_pendulum
description: "Cart-pendulum of ch. 4 (sec. 4.5): dt 0.04, unknown cart drag theta(p_dot), ||d|| <= 0.001"
phi_max: 0.52
phi_dot_max: 1.57
p_max: 200.0
p_dot_max: 2.5
u_max: 5.0
noise: 0.001        # M_d: d_t uniform in the 4-ball of this radius
x0: [0.0, 0.0, 0.0, 0.0]
drag_a: 0.1         # theta(p_dot) = a exp(-b / (p_dot^2 + eps)) p_dot^2 + base
drag_b: 8.0
drag_eps: 0.01
drag_base: 0.9
prior_centre: 1.0   # Theta^0 = B(1, 0.99) in every cell
prior_radius: 0.99
