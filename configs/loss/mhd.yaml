# SLSTM+MHD baseline: NLL + weight · mean Mahalanobis distance.
name: mhd
regime: nll
space: position    # cumulated position Gaussians (the training space was measured for NLL only)
weight: 10.0
