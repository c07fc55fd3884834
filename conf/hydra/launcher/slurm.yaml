# SLURM through hydra-submitit-launcher (pip install 'rlc-cli[slurm]'): rlc run -m hydra/launcher=slurm ...
# Set the partition (and account/qos) for your cluster, e.g. hydra.launcher.partition=gpu.
defaults:
  - submitit_slurm
timeout_min: 60
cpus_per_task: 1
mem_gb: 4
tasks_per_node: 1
nodes: 1
array_parallelism: 64
