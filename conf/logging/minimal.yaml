# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run logging=minimal --cfg job
name: minimal
description: "parquet only (no Rerun recording): for large sweeps"
rerun: false
rerun_horizon: false
