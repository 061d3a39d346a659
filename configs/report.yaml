# python -m calibration.report [profile=quick] [allow_missing=false] [out_dir=reports] [paths.mlflow_experiment=calibration]
# Reads MLflow only: the runs tagged profile=<profile.name>.
defaults:
  - paths: default
  - planning: default   # the freeze rule in force: rows planned under another print as --
  - profile: quick
  - _self_

# A table counts the runs of each cell's default configuration (configs/study.yaml with the
# cell's model / loss / data / split / seed, this profile as given) plus these Hydra overrides
# applied to every cell, e.g. [model.train.cdf.lr=3e-4]; other runs are listed as left out.
cell_overrides: []
allow_missing: false   # true: render cells without a usable run as --, instead of refusing
out_dir: reports

figures:
  cdf:               # Fig. 3: CDFs of squared Mahalanobis distances vs chi-squared(2)
    arch: slstm
    dataset: univ
    losses: [nll, mhd, cdf]
  trajectories:      # Fig. 5: predictions with 1-sigma ellipses, one panel per loss
    arch: slstm
    dataset: zara
    losses: [nll, cdf]
    scene: null      # a window index of predictions.npz; null: the fullest with <= max_peds
    max_peds: 6
  rollouts:          # Fig. 6: the planner's rollout figures, nll vs cdf
    arch: dstigcn
    dataset: zara
    losses: [nll, cdf]
    scenario: null   # a scenario name (or figure stem rollout_<scenario>_<pair>); null: cdf won, nll did not

claims:
  ade_tolerance: 0.10  # "comparable ADE": the cdf model's average ADE at most 10 % above nll's

hydra:
  run:
    dir: ${paths.runs_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}_report
  job:
    chdir: false
