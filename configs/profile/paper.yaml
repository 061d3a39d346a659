# @package _global_
# The paper's epochs (the model's own training settings).
profile:
  name: paper
  max_epochs: null
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  epoch_scale: []          # no cell on an epoch budget (see profile/claims.yaml)
  plan_max_scenarios: null  # every scenario
divergence:               # not part of the cell: it judges a run, it does not change it
  max_ade_ratio: 5.0      # fail a run whose final val ADE exceeds 5 × the constant-velocity one
slurm:                      # what one SLURM job of a cell asks for (hydra/launcher=slurm)
  minutes: 720
  mem_gb: 8
reproduce:
  budget_checks: []
  readings:                # training sweeps behind the report's readings (calibration.readings)
    - ["model=vlstm,social_stgcnn", loss=nll, "data=zara,hotel", space=position]
    - ["model=vlstm,slstm,social_stgcnn,dstigcn", loss=cdf, "data=eth,hotel,univ,zara", loss.pooling=scene]
  side_readings: true      # last.ckpt and dropout side evaluations of every cell
  seeds: "0,1,2"          # make reproduce's default seeds
