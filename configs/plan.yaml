# python -m calibration.plan ckpt=<path> data=zara          (a trained predictor)
# python -m calibration.plan predictor=constant_velocity data=eth
# python -m calibration.plan scene_file=<tracks.txt> start=[x,y] goal=[x,y]
defaults:
  - paths: default
  - planning: default
  - data: null            # the dataset whose test-part scenarios are planned
  - _self_

ckpt: null                # a Forecaster checkpoint (its MLflow run receives plan/*)
predictor: constant_velocity   # used when no ckpt is given
constant_velocity:
  sigma0: 0.1             # σ at the first predicted step (m)
  growth: 0.05            # σ growth per step (m)
out_dir: null             # default runs/plan/<checkpoint run or predictor>-<dataset>
max_scenarios: null       # plan only the first few scenarios
recalibration: null       # scale | scale_per_step | isotonic (with ckpt=): post-hoc covariance
fit_split: null           #   scales fitted on the checkpoint's val split; planned in a new run
scene_file: null          # a user's four-column tracks file: one episode from start to goal
start: null
goal: null

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_plan
  job:
    chdir: false
