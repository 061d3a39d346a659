# Parallel jobs on this machine's cores (joblib): hydra/launcher=local (the study's default).
defaults:
  - joblib

n_jobs: ${oc.env:CALIBRATION_JOBS,2}
backend: loky
