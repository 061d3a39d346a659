# python -m calibration.train model=vlstm loss=cdf data=zara split=in_distribution profile=quick seed=0
defaults:
  - paths: default
  - data: zara
  - split: in_distribution
  - model: vlstm
  - loss: nll
  - trainer: cpu
  - profile: quick        # after trainer: a profile may pin trainer.* (fidelity: threads)
  - _self_

seed: 0
space: ${loss.space}     # position | displacement: where the loss lives (default: the loss's own)
ckpt_path: null          # .../last.ckpt resumes that training (same MLflow run)
windows:
  min_peds: 2            # a window needs this many pedestrians present in all 20 frames
train:
  loop: ours             # ours | original: the original code bases' training loop, for
                         # every architecture with loss=nll (calibration/forecasting/loops.py)
  validation: best       # best | none: the split's validation part chooses the epoch (best.ckpt =
                         # the best by `monitor`), or its windows train and best.ckpt is the last
                         # epoch (calibration/forecasting/fitting.py validation_mode)
monitor: val/loss        # checkpoint selection metric (lower is better)
verbose: false           # true: library notices and the model summary on the console too
# divergence.max_ade_ratio (set by the profile: paper 5, quick 50): a training whose best
# epoch (by `monitor`, the checkpoint it is scored on) has a val ADE above this × the
# constant-velocity predictor's on the same split (or that turns non-finite at any step) ends
# FAILED with the reason in tag `failure`.

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_${model.name}_${loss.name}_${data.name}
  sweep:
    dir: ${paths.runs_dir}/hydra/multirun_${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
