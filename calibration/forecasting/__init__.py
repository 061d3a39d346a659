"""What trains and scores one forecaster: the LightningModule, fitting, scoring on a split,
post-hoc recalibration, a checkpoint's scorecard."""
