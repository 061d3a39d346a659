# @package _global_
# The paper's claims on one 2-core machine: one seed, every scenario planned, the paper's
# epochs wherever they fit. Cells that cannot fit train on an epoch budget (calibration/budget.py):
# their runs carry the tag epoch_budget and every table flags them. Sized from the measured cost
# of its cells on this machine (README, The claims profile): the NLL / MHD cells on ETH and
# HOTEL run the paper's epochs, everything else is on a budget.
profile:
  name: claims
  max_epochs: null
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  plan_max_scenarios: null  # every scenario
  epoch_scale:              # the first matching rule (keys: arch, loss, split, dataset) wins
    - {arch: dstigcn, split: leave_one_out, scale: 0.005}  # 1 NLL / 3 CDF epochs (Table IV)
    - {arch: dstigcn, dataset: univ, scale: 0.005}
    - {loss: cdf_level, scale: 0.02}  # our variant (issue 11), not a paper cell
    - {dataset: univ, scale: 0.02}
    - {dataset: zara, scale: 0.1}
    - {loss: cdf, scale: 0.5}         # ETH and HOTEL: 300 of the 600 CDF epochs
divergence:
  max_ade_ratio: 20.0       # a cell of 1-3 epochs is far from trained, not diverged
slurm:                      # what one SLURM job of a cell asks for (hydra/launcher=slurm)
  minutes: 240
  mem_gb: 8
reproduce:
  seeds: "0"
  # The checks and readings train one cell at a time on each of the machine's two jobs, in the
  # order listed (calibration/reproduce.py): the longest first, so none is left alone at the end.
  budget_checks:            # a cell of each budgeted kind, also trained at its full epochs
    - [model=social_stgcnn, loss=cdf, data=univ]                      # 16 min
    - [model=dstigcn, loss=nll, data=univ, split=leave_one_out]       # 12 min
    - [model=social_stgcnn, loss=cdf, data=zara]
    - [model=vlstm, loss=cdf, data=hotel]
  readings:                 # the trainings behind the report's readings (calibration.readings)
    - ["model=slstm,vlstm,dstigcn,social_stgcnn", loss=cdf, "data=hotel,eth", loss.pooling=scene]
    - ["model=dstigcn,social_stgcnn", loss=cdf, data=zara, loss.pooling=scene]
    - ["model=vlstm,social_stgcnn", loss=nll, "data=zara,hotel", space=position]
  side_readings: true       # last.ckpt and dropout side evaluations of every cell
