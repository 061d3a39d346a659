# Vanilla LSTM (Golchoubian et al., PolarCollisionGrid / quancore social-lstm settings).
defaults:
  - /training@train.cdf: cdf   # the CDF loss's settings, shared
  - _self_
name: vlstm
net:
  embedding_size: 64
  hidden_size: 128
  dropout: 0.5
  score_observed: false   # true: also score the observed transitions (the original does)
beta: 2.0            # CDF-loss weight (paper, Implementation Details)
train:
  nll:               # the original's settings: RMSprop 1e-3, 200 epochs, 10 scenes per step
    optimizer: rmsprop
    lr: 0.001
    weight_decay: 0.0
    momentum: 0.0
    scheduler: null
    epochs: 200
    batch_size: 10
    gradient_clip: null
  # cdf: the paper's settings for its loss, shared (configs/training/cdf.yaml)
