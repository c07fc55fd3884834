# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run logging=default --cfg job
name: default
description: "parquet per iteration + Rerun recording + printed summary"
