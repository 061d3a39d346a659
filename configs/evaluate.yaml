# python -m calibration.evaluate ckpt=<path> [out_dir=<dir>] [space=position|displacement]
defaults:
  - paths: default
  - _self_

ckpt: null          # a Forecaster checkpoint (best.ckpt / last.ckpt)
out_dir: null       # default: the checkpoint's folder / eval
space: null         # default: the space the checkpoint was trained in
batch_size: 64      # scenes per forward pass
samples: 20         # best-of-N
seed: 0

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_evaluate
  job:
    chdir: false
