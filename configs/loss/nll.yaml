name: nll
regime: nll        # which of the model's training settings (model.train.<regime>) apply
space: displacement  # the originals' training: per-step displacement Gaussians (README, training space)
