# The paper's training settings for its CDF loss (Implementation Details), shared by every
# architecture as model.train.cdf: Adam 1e-3, 600 epochs, no scheduler, no clipping, with the
# model's own batching (its NLL settings' batch size; DSTIGCN adds its gradient accumulation).
optimizer: adam
lr: 0.001
weight_decay: 0.0
scheduler: null
epochs: 600
batch_size: ${..nll.batch_size}
gradient_clip: null
