# Few epochs on a few batches, same code path: the whole study, tables and figures included,
# runs on a 2-core CPU in minutes.
name: quick
max_epochs: 3
limit_train_batches: 15
limit_val_batches: 5
plan_max_scenarios: 2   # scenarios planned per dataset in the study (each × 4 start-goal pairs)
