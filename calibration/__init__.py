"""calibration: Gaussian pedestrian-trajectory predictors with calibrated uncertainty."""

OBS_LEN = 8
PRED_LEN = 12
FRAME_STEP_S = 0.4
