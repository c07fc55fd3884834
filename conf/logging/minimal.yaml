name: minimal
description: "parquet only (no Rerun recording): for large sweeps"
parquet: true
rerun: false
rerun_horizon: false
rerun_tube_every: 5   # the tube s_l along the horizon (bar chart) every k-th step
print_summary: true
tube_states: null      # two state names, e.g. [z, z_dot]: the planned tube cross-sections as polygons in that plane
