# @package _global_
# The paper's claims on one 2-core machine: one seed, every scenario planned, the paper's
# epochs wherever they fit. Cells that cannot fit train on an epoch budget (calibration/budget.py):
# their runs carry the tag epoch_budget and every table flags them. Sized from the per-cell
# projection of `make bench` (README, Results).
profile:
  name: claims
  max_epochs: null
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  plan_max_scenarios: null  # every scenario
  epoch_scale:              # the first matching rule (keys: arch, loss, split, dataset) wins
    - {arch: dstigcn, split: leave_one_out, scale: 0.02}
    - {arch: dstigcn, dataset: univ, scale: 0.05}
    - {arch: dstigcn, dataset: zara, scale: 0.25}
    - {dataset: univ, scale: 0.1}
    - {loss: cdf_level, scale: 0.25}  # our variant (issue 11), not a paper cell
divergence:
  max_ade_ratio: 5.0
reproduce:
  seeds: "0"
  budget_checks:            # one cell of each budgeted kind, also trained at its full epochs
    - [model=vlstm, loss=nll, data=univ]
    - [model=dstigcn, loss=nll, data=zara]
    - [model=dstigcn, loss=nll, data=univ, split=leave_one_out]
