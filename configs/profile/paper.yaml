# The paper's epochs (the model's own training settings).
name: paper
max_epochs: null
limit_train_batches: 1.0
limit_val_batches: 1.0
plan_max_scenarios: null  # every scenario
