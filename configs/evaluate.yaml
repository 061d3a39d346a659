# python -m calibration.evaluate ckpt=<path> [out_dir=<dir>] [space=position|displacement]
# python -m calibration.evaluate model=social_stgcnn weights=<file.pth> data=eth \
#        split=leave_one_out out_dir=<dir>          (published weights, no checkpoint)
defaults:
  - paths: default
  - model: null      # with weights=: the architecture config (model/<name>.yaml)
  - data: null       # with weights=: the dataset to score
  - split: leave_one_out
  - _self_

ckpt: null          # a Forecaster checkpoint (best.ckpt / last.ckpt)
out_dir: null       # default: <checkpoint folder>/eval, or runs/eval/<model>-<data> for weights
space: null         # default: the space the checkpoint was trained in (weights: position)
batch_size: 64      # scenes per forward pass
samples: 20         # best-of-N
seed: 0
verbose: false      # true: library notices on the console too (else only in the log file)

# Published weights (plain state_dicts) instead of a checkpoint; the architecture options are
# model.net.*, e.g. model.net.integer_offsets=true for DSTIGCN's original behaviour.
weights: null       # path to a .pth state_dict
windows:
  min_peds: 2

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_evaluate
  job:
    chdir: false
