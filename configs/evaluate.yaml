# python -m calibration.evaluate ckpt=<path> [out_dir=<dir>]       (the cell's own test/*)
# python -m calibration.evaluate ckpt=<path> data=hotel | score.space=displacement | samples=5 ...
#        (a side evaluation: a child run of the training run; the cell's metrics stay)
# python -m calibration.evaluate model=social_stgcnn weights=<file.pth> data=eth \
#        split=leave_one_out out_dir=<dir>          (published weights, no checkpoint)
defaults:
  - paths: default
  - model: null      # with weights=: the architecture config (model/<name>.yaml); not with ckpt=
  - data: null       # weights=: the dataset to score; ckpt=: another dataset (side evaluation)
  - split: null      # default: the checkpoint's split (weights: leave_one_out)
  - _self_

ckpt: null          # a Forecaster checkpoint (best.ckpt / last.ckpt)
out_dir: null       # default: <checkpoint folder>/eval[/<what differs>], runs/eval/<model>-<data>
score:              # where and how ΔESV and the NLL are scored (calibration/metrics/scoring_reading.py);
                    #   the cell's own: position, keep, pooled, whatever space the model trained in
  space: position   # position | displacement (per-step Gaussians) | position_step (position means,
                    #   per-step covariances) | sampled (samples= trajectories drawn per step and
                    #   cumulative-summed, their empirical covariance)
  correlation: keep # keep | drop (ρ of the predicted displacement Gaussians set to 0)
  pooling: pooled   # pooled (every pedestrian-step) | per_step (each step, then their mean)
batch_size: 64      # scenes per forward pass
samples: null       # best-of-N; default the paper's 20
seed: null          # best-of-N samples and, with eval_dropout, the dropout masks; default the
                    #   checkpoint's training seed (weights: 0)
eval_dropout: false # true: dropout layers stay active at scoring (as the original DSTIGCN)
recalibration: null # scale | scale_per_step | isotonic | conformal: post-hoc, fitted on fit_split
fit_split: null     # val (default for checkpoints) | train; published weights must name one
verbose: false      # true: library notices on the console too (else only in the log file)

# Published weights (plain state_dicts) instead of a checkpoint; the architecture options are
# model.net.*, e.g. model.net.integer_offsets=true for DSTIGCN's original behaviour.
weights: null       # path to a .pth state_dict
windows:
  min_peds: null    # default: the checkpoint's (weights: 2)

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_evaluate
  job:
    chdir: false
