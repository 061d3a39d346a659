accelerator: cpu
devices: 1
precision: 32
num_workers: 0
