name: nll
regime: nll        # which of the model's training settings (model.train.<regime>) apply
