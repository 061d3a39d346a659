# Per scene file, a temporal cut: train = first 70 % of frames (its last 10 % = validation),
# test = last 30 %.
name: in_distribution
cut: 0.7
val_share: 0.1
use_extras: false
unit: frames        # frames | windows | pedestrians: what the 70 % counts (calibration.data.splits)
