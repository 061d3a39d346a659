# Few epochs, same code path: the whole pipeline runs on a 2-core CPU in minutes.
name: quick
max_epochs: 3
limit_train_batches: 1.0
limit_val_batches: 1.0
plan_max_scenarios: 2   # scenarios planned per dataset in the study (each × 4 start-goal pairs)
