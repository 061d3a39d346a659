# DSTIGCN (Chen et al., 2025): deformable spatio-temporal interaction graph, ~17,667 parameters.
defaults:
  - /training@train.cdf: cdf   # the CDF loss's settings, shared
  - _self_
name: dstigcn
net:
  integer_offsets: false   # true: the original's integer-rounded offsets (no offset gradient)
  always_dropout: false    # true: the original's dropout, active at test time too
  dropout: 0.1
beta: 4.0
train:
  nll:               # the original's: Adam 0.01, wd 1e-4, MultiStepLR [50, 100] γ 0.5,
    optimizer: adam  # 100 epochs, one step per 128 scene graphs, gradient-norm clip 10
    lr: 0.01
    weight_decay: 0.0001
    scheduler: {name: multistep, milestones: [50, 100], gamma: 0.5}
    epochs: 100
    batch_size: 32     # scenes per forward; × accumulate = 128 scene graphs per step
    accumulate: 4      # (attention maps grow with N², so 128 padded scenes at once cost GBs)
    bucket_pool: null  # size buckets over the whole epoch: the least padding (cost ∝ N²)
    gradient_clip: 10.0
  cdf:               # the paper's (configs/training/cdf.yaml)
    accumulate: ${..nll.accumulate}
    bucket_pool: ${..nll.bucket_pool}
