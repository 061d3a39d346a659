# python -m calibration.plan ckpt=<path> data=zara          (a trained predictor)
# python -m calibration.plan predictor=constant_velocity data=eth planning.sim.protocol=strict
# python -m calibration.plan scene_file=<tracks.txt> start=[x,y] goal=[x,y]
# The planning group is calibration.planning.config.PlanningConfig (Hydra ConfigStore):
# planning.planner.<Table I weight or bound>, planning.sim.<protocol | max_time_s | ...>.
defaults:
  - paths: default
  - planning: default
  - split: in_distribution  # the constant-velocity baseline's test part (a ckpt uses its own)
  - data: null            # the dataset whose test-part scenarios are planned
  - _self_

ckpt: null                # a Forecaster checkpoint (its MLflow run receives plan/*)
predictor: constant_velocity   # used when no ckpt is given
constant_velocity:
  sigma0: 0.1             # σ at the first predicted step (m)
  growth: 0.05            # σ growth per step (m)
out_dir: null             # default runs/plan/<checkpoint run or predictor>-<dataset>-<protocol>
max_scenarios: null       # plan only the first few scenarios
episode: null             # <scenario>:<pair> (e.g. hotel/003:bottom_top): that one episode, every
figure_step: null         #   step in steps.csv, a figure with the regions at this step (default: last)
recalibration: null       # scale | scale_per_step | isotonic | conformal (with ckpt=): post-hoc
fit_split: null           #   scales fitted on the checkpoint's val split; in that side run
scene_file: null          # a user's four-column tracks file: one episode from start to goal
start: null
goal: null
verbose: false            # true: library notices on the console too (else only in the log file)

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_plan
  job:
    chdir: false
