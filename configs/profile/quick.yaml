# @package _global_
# Few epochs on a few batches, same code path: the whole study, tables and figures included,
# runs on a 2-core CPU in minutes.
profile:
  name: quick
  max_epochs: 3
  limit_train_batches: 15
  limit_val_batches: 5
  epoch_scale: []          # no cell on an epoch budget (see profile/claims.yaml)
  plan_max_scenarios: 2   # scenarios planned per dataset in the study (each × 4 start-goal pairs)
divergence:               # not part of the cell: it judges a run, it does not change it
  max_ade_ratio: 50.0     # 45 batches leave a model far from trained (Social-STGCNN: ~11 × CV)
slurm:                      # what one SLURM job of a cell asks for (hydra/launcher=slurm)
  minutes: 30
  mem_gb: 4
reproduce:
  budget_checks: []
  readings: []             # training sweeps behind the report's readings
  side_readings: false     # last.ckpt / dropout side evaluations (the smoke test skips them)
  seeds: "0"              # make reproduce's default seeds
