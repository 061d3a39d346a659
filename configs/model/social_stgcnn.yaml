# Social-STGCNN (Mohamed et al., CVPR 2020): one ST-GCN block + TXP-CNN, 7,596 parameters.
defaults:
  - /training@train.cdf: cdf   # the CDF loss's settings, shared
  - _self_
name: social_stgcnn
net:
  kernel_size: 3
  dropout: 0.0
beta: 2.0
train:
  nll:               # the original's: SGD 0.01 (no momentum), StepLR(150, 0.2), 250 epochs,
    optimizer: sgd   # one step per 128 scene graphs, no clipping
    lr: 0.01
    weight_decay: 0.0
    momentum: 0.0
    scheduler: {name: step, step_size: 150, gamma: 0.2}
    epochs: 250
    batch_size: 128
    gradient_clip: null
  # cdf: the paper's settings for its loss, shared (configs/training/cdf.yaml)
