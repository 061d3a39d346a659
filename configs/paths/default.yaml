# Data root: CALIBRATION_DATA when set, else data/eth_ucy (filled by `make data`).
data_dir: ${oc.env:CALIBRATION_DATA,data/eth_ucy}
runs_dir: runs
# Results record (calibration/records.py): one committed folder per finished study cell.
results_dir: ${oc.env:CALIBRATION_RESULTS,results}
checkpoints_dir: ${paths.runs_dir}/checkpoints
# Embedded MLflow store; MLFLOW_TRACKING_URI points at another (e.g. a shared server).
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///runs/mlflow.db}
mlflow_experiment: calibration   # MLflow experiment of every run
