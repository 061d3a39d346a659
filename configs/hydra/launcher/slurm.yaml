# SLURM through submitit: hydra/launcher=slurm (one job per study cell).
defaults:
  - submitit_slurm

timeout_min: 720
cpus_per_task: 4
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 16
nodes: 1
partition: null
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
