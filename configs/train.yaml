# python -m calibration.train model=vlstm loss=cdf data=zara split=in_distribution profile=quick seed=0
defaults:
  - paths: default
  - data: zara
  - split: in_distribution
  - model: vlstm
  - loss: nll
  - profile: quick
  - trainer: cpu
  - _self_

seed: 0
space: position          # position | displacement: where losses and calibration metrics live
ckpt_path: null          # .../last.ckpt resumes that training (same MLflow run)
windows:
  min_peds: 2            # a window needs this many pedestrians present in all 20 frames
monitor: val/loss        # checkpoint selection metric (lower is better)
verbose: false           # true: library notices and the model summary on the console too

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_${model.name}_${loss.name}_${data.name}
  sweep:
    dir: ${paths.runs_dir}/hydra/multirun_${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
