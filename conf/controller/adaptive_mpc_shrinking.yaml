# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=adaptive_mpc_shrinking --cfg job
name: adaptive_mpc_shrinking
description: "Ch. 4 comparator (variant of [78]): the same shrinking-horizon tube NLP, one partition, no q-tube, no benchmark"
input_headroom: 0.0       # the comparator's calibrated configuration: untightened inputs (H2); 100 as RAEILC
