name: periodic
description: "Ch. 3 Algorithm 2: one ball B(c^i, z^i) per intra-cycle index, filtered-regressor update"
K_omega: 0.99
beta: 1.0
reading: decoupled   # decoupled (running estimate apart from the accepted ball) | literal
centre: null         # null: the plant's prior_centre
radius: null         # null: the plant's prior_radius
