# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=cart_pendulum --cfg job
name: cart_pendulum
description: "Cart-pendulum of ch. 4 (sec. 4.5): dt 0.04, unknown cart drag theta(p_dot), ||d|| <= 0.001"
