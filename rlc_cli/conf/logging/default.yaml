name: default
description: "parquet per iteration + Rerun recording + printed summary"
parquet: true
rerun: true
rerun_horizon: true
print_summary: true
