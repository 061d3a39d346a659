# @package _global_
# The paper's claims on one 2-core machine: one seed, every scenario planned, the paper's
# epochs wherever they fit. Cells that cannot fit train on an epoch budget (calibration/budget.py):
# their runs carry the tag epoch_budget and every table flags them. Sized from the per-cell
# projection of `make bench` and the measured claims run (README, The claims profile).
profile:
  name: claims
  max_epochs: null
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  plan_max_scenarios: null  # every scenario
  epoch_scale:              # the first matching rule (keys: arch, loss, split, dataset) wins
    - {arch: dstigcn, split: leave_one_out, loss: nll, scale: 0.02}
    - {arch: dstigcn, split: leave_one_out, scale: 0.01}
    - {arch: dstigcn, dataset: univ, scale: 0.02}
    - {loss: cdf_level, scale: 0.05}  # our variant (issue 11), not a paper cell
    - {arch: dstigcn, dataset: zara, scale: 0.25}
    - {dataset: univ, scale: 0.05}
    - {arch: slstm, dataset: zara, scale: 0.5}
divergence:
  max_ade_ratio: 5.0
reproduce:
  seeds: "0"
  budget_checks:            # one cell of each budgeted kind, also trained at its full epochs
    - [model=social_stgcnn, loss=cdf, data=univ]
    - [model=slstm, loss=nll, data=zara]
    - [model=dstigcn, loss=nll, data=zara]
    - [model=dstigcn, loss=nll, data=univ, split=leave_one_out]
  readings:                 # the trainings behind the report's readings (calibration.readings)
    - ["model=vlstm,social_stgcnn", loss=nll, "data=zara,hotel", space=displacement]
    - ["model=vlstm,slstm,social_stgcnn,dstigcn", loss=cdf, "data=eth,hotel", loss.pooling=scene]
    - ["model=social_stgcnn,dstigcn", loss=cdf, data=zara, loss.pooling=scene]
  side_readings: true       # last.ckpt and dropout side evaluations of every cell
