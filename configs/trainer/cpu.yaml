accelerator: cpu
devices: 1
precision: 32
num_workers: 0
threads: null       # torch CPU threads (null: torch's default); 1 avoids oversubscription when jobs share cores
slurm_gpus: 0       # GPUs a SLURM job of this trainer asks for (hydra/launcher=slurm)
optimizer_impl: foreach  # foreach (= loop, bit for bit, faster) | loop | fused (adam/sgd; rounds apart)
