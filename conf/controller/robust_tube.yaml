# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=robust_tube --cfg job
name: robust_tube
description: "Robust tube MPC: the lambda-contractive tube with learning off (Theta_k = Theta_0, theta_hat fixed)"
