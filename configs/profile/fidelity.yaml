# @package _global_
# Fidelity under seed noise (docs/fidelity.md): the paper's Table II and III cells on ETH and
# HOTEL at the paper's full epochs over six seeds, every scenario planned under both protocols;
# then the CDF loss's pooling per scene and the level-grid CDF loss on the same cells (issue
# 18's order when compute runs short), then the shift rows, the space reading, the ensemble,
# the online rows with memory, ZARA's seeds 0-2, the readings of the training loop, the MHD
# weight, validation and the split, and ZARA's seeds 3-5. Each finished cell leaves its
# results record in results/fidelity/ (calibration/experiments/record.py).
profile:
  name: fidelity
  max_epochs: null
  limit_train_batches: 1.0
  limit_val_batches: 1.0
  epoch_scale: []           # every cell at the model's own epochs
  plan_max_scenarios: null  # every scenario
planning:                   # not part of the cell: the record's episodes were planned under the
  sim:                      # freeze rule before the standstill default (docs/planning.md); a
    freeze: motion          # cell planned under another rule is planned again, not retrained,
    freeze_window_s: 2.0    # so dropping these two lines re-plans the record from its checkpoints
trainer:
  threads: 1                # torch's CPU threads: the record reproduces at this count only
                            # (another count sums in another order: another draw)
divergence:                 # not part of the cell: it judges a run, it does not change it
  max_ade_ratio: 10.0       # a bad seed is data here (VLSTM NLL ETH reaches ~4 m ADE)
report:                     # what the report covers (configs/report.yaml)
  datasets: [eth, hotel]
  skip_tables: [tp_ood]     # Table IV is leave-one-out: not in this profile
  add_tables: [tp_ensemble] # the NLL seeds as one deep ensemble, planned
  allow_missing: true       # a study under way: cells without a run print as --, listed
  compare_with: reports/claims  # the one-seed report whose verdicts it revisits
  base_datasets: [eth, hotel]   # a dataset beyond these (ZARA) lists the verdicts it changes
figures:                    # the report's figures on this profile's datasets
  cdf: {dataset: hotel}
  trajectories: {dataset: hotel}
  rollouts: {dataset: hotel}
slurm:                      # what one SLURM job of a cell asks for (hydra/launcher=slurm)
  minutes: 120
  mem_gb: 8
reproduce:
  seeds: "0,1,2,3,4,5"
  experiments: []           # no whole-table sweep: the cells below, one a job
  budget_checks: []
  readings: []
  side_readings: false      # done inside each cell (experiment=fidelity: study.readings)
  # One-cell jobs on the pool, stage after stage; within a stage seed by seed (so a study cut
  # short has whole seeds), each seed's cells in the order listed (the longest first).
  stages:
    - # the paper's cells: Table III (4 architectures x NLL / CDF) and Table II's SLSTM + MHD
      - [experiment=fidelity, "model=dstigcn,social_stgcnn,slstm,vlstm", "loss=cdf,nll", "data=eth,hotel"]
      - [experiment=fidelity, model=slstm, loss=mhd, "data=eth,hotel"]
    - # the pooling reading: the CDF loss pooled per scene (not planned)
      - [experiment=fidelity, study.plan=false, "model=dstigcn,social_stgcnn,slstm,vlstm", loss=cdf, "data=eth,hotel", loss.pooling=scene]
    - # our variant: the CDF loss on the confidence-level grid
      - [experiment=fidelity, "model=dstigcn,social_stgcnn,slstm,vlstm", loss=cdf_level, "data=eth,hotel"]
    - # calibration under shift (no training: rows added to the paper cells' checkpoints):
      # NLL + conformal, NLL + ACI and CDF + ACI, planned under both protocols
      - [experiment=fidelity, "study.recalibrations=[scale,conformal]", "study.online=[aci]", "model=dstigcn,social_stgcnn,slstm,vlstm", "loss=cdf,nll", "data=eth,hotel"]
    - # the space reading over seeds (the disagreement no seed explains, issue 18's candidate):
      # the NLL baselines trained in position space (default: displacement), not planned
      - [experiment=fidelity, study.plan=false, "model=dstigcn,social_stgcnn,slstm,vlstm", loss=nll, "data=eth,hotel", space=position]
    - # the deep ensemble (beyond the paper; no training): each NLL cell's six seeds
      # moment-matched into one Gaussian per pedestrian and step, scored and planned under both
      # protocols, in a side run of the lowest seed that trained (the other seeds' jobs are done)
      - [experiment=fidelity, "study.ensemble=[0,1,2,3,4,5]", "model=dstigcn,social_stgcnn,slstm,vlstm", loss=nll, "data=eth,hotel"]
    - # online calibration that carries over the episodes (no training; docs/conformal.md):
      # per-horizon ACI and the quantile tracker with memory across episodes, planned under
      # both protocols, beside the shift stage's ACI that restarts each episode
      - [experiment=fidelity, "study.online=[aci_horizon-dataset,quantile-dataset]", "model=dstigcn,social_stgcnn,slstm,vlstm", "loss=cdf,nll", "data=eth,hotel"]
    - # ZARA (issue 32), seeds 0-2 first: the paper cells with their NLL + scaling, conformal
      # and ACI rows, and SLSTM + MHD, planned under both protocols (docs/fidelity.md: cost)
      - [experiment=fidelity, "study.recalibrations=[scale,conformal]", "study.online=[aci]", "model=dstigcn,social_stgcnn,slstm,vlstm", "loss=cdf,nll", data=zara, "seed=0,1,2"]
      - [experiment=fidelity, model=slstm, loss=mhd, data=zara, "seed=0,1,2"]
    - # the training loop as a reading (docs/paper_choices.md): the original code bases' loop
      # of each architecture, with its NLL; not planned
      - [experiment=fidelity, study.plan=false, "model=dstigcn,social_stgcnn,slstm,vlstm", loss=nll, "data=eth,hotel", train.loop=original]
    - # the MHD weight as a reading: SLSTM + MHD's Mahalanobis term at 1 (default 10, whose
      # regions cover everything at the first step on ETH); not planned
      - [experiment=fidelity, study.plan=false, model=slstm, loss=mhd, "data=eth,hotel", loss.weight=1.0]
    - # validation as a reading: none (the validation windows train, the last epoch is kept;
      # docs/paper_choices.md) against best-by-validation; no recalibration (it fits on the
      # validation windows), not planned
      - [experiment=fidelity, study.plan=false, "study.recalibrations=[]", "model=dstigcn,social_stgcnn,slstm,vlstm", "loss=cdf,nll", "data=eth,hotel", train.validation=none]
    - # the split as a reading: the 70 % cut counted in windows (docs/metrics.md, the splits);
      # its test part is not the planner's frames: not planned
      - [experiment=fidelity, study.plan=false, "model=dstigcn,social_stgcnn,slstm,vlstm", "loss=cdf,nll", "data=eth,hotel", split.unit=windows]
    - # ZARA's seeds 3-5, last
      - [experiment=fidelity, "study.recalibrations=[scale,conformal]", "study.online=[aci]", "model=dstigcn,social_stgcnn,slstm,vlstm", "loss=cdf,nll", data=zara, "seed=3,4,5"]
      - [experiment=fidelity, model=slstm, loss=mhd, data=zara, "seed=3,4,5"]
