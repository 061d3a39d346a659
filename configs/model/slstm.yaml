# Social-LSTM (Alahi et al.; Golchoubian et al.'s version): 4×4 social grid over 8 m.
defaults:
  - /training@train.cdf: cdf   # the CDF loss's settings, shared
  - _self_
name: slstm
net:
  embedding_size: 64
  hidden_size: 128
  grid_size: 4
  neighborhood_size: 8.0
  dropout: 0.5
  score_observed: false   # true: also score the observed transitions (the original does)
beta: 1.0            # CDF-loss weight (paper, Implementation Details)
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
