# SLURM through submitit: hydra/launcher=slurm (one job per study cell). What a job asks for
# follows the job: GPUs only under trainer=gpu (trainer.slurm_gpus), as many CPUs as its torch
# threads (trainer.threads), memory and time from the profile's slurm block (not part of the cell key); every value is
# a command-line override, e.g. hydra.launcher.partition=cpu hydra.launcher.timeout_min=60.
defaults:
  - submitit_slurm

timeout_min: ${oc.select:slurm.minutes,720}
cpus_per_task: ${oc.select:trainer.threads,1}
gpus_per_node: ${trainer.slurm_gpus}
tasks_per_node: 1
mem_gb: ${oc.select:slurm.mem_gb,8}
nodes: 1
partition: null
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
