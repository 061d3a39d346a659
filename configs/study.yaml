# One study cell per job: python -m calibration.study -m experiment=table3 seed=0
# (see calibration/study.py). Everything of configs/train.yaml applies.
defaults:
  - planning: default  # before train: a profile may pin planning.* (fidelity: its freeze rule)
  - train
  - _self_
  - experiment: null
  - override hydra/launcher: local   # hydra/launcher=slurm on a cluster

trainer:
  threads: 1                  # torch threads per job (jobs run side by side)

study:
  plan: false                 # plan the cell with the MPC after evaluation (Table III)
  protocols: [paper, strict]  # planned under each (paper: Table III; strict: its twin table)
  beyond_protocols: [paper]   # rows outside Table III (cdf_level, isotonic): only tp_recal reads them
  max_scenarios: ${profile.plan_max_scenarios}
  eval_batch_size: 64
  recalibrations: []          # post-hoc rows of a cell, e.g. [scale, isotonic] (side runs, no training)
  recalibrate_losses: [nll]   # the losses whose cells get those rows
  online: []                  # rows planned with an online calibration in the loop, e.g. [aci]
  online_losses: [nll, cdf]   # the losses whose cells get those rows
  ensemble: []                # seeds planned as one moment-matched ensemble of the cell (a side run of the lowest finished seed), e.g. [0,1,2,3,4,5]
  readings: false             # the readings' side evaluations (last.ckpt, dropout) in the cell
  keep_going: true            # a failed cell is reported, the sweep goes on

hydra:
  hydra_logging:
    root:
      level: ${log_level:${verbose}}   # the launcher's job list only with verbose=true
  callbacks:
    progress:                 # cells-done / cells-total and the time left in each end line
      _target_: calibration.core.console.SweepProgress
    tracking_store:
      _target_: calibration.experiments.cells.PrepareTrackingStore
    stop_together:            # SIGTERM / SIGINT stop the sweep and its workers (runs KILLED)
      _target_: calibration.core.sweep.StopTogether
  sweep:
    dir: ${paths.runs_dir}/hydra/study
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [experiment]
planning:
  workers: 1                  # jobs already run side by side
