# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run runner=long --cfg job
name: long
description: "10 iterations of 300 steps (30 s each), learning carried over"
iterations: 10
steps: 300
