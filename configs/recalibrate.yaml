# python -m calibration.recalibrate ckpt=<best.ckpt> method=scale|scale_per_step|isotonic
# Fits on the checkpoint's validation split (fit_split=), saves the recalibrator beside the
# checkpoint and scores the test split in a new MLflow run. Every option of evaluate applies.
defaults:
  - evaluate
  - planning: default   # isotonic matches the planner's collision probability planning.planner.p_col
  - _self_

method: scale
recalibration: ${method}

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_recalibrate
