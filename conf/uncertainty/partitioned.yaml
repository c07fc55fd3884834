# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run uncertainty=partitioned --cfg job
name: partitioned
description: "Ch. 4 sec. 4.4: 100 cells along p_dot, per-cell estimator, Lipschitz propagation, interpolation"
