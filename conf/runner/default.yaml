# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run runner=default --cfg job
name: default
description: "iterations x steps; plant reset between iterations, learned state carried over"
