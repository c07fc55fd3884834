name: minimal
description: "parquet only (no Rerun recording): for large sweeps"
parquet: true
rerun: false
rerun_horizon: false
print_summary: true
