# SLSTM+MHD baseline: NLL + weight · mean Mahalanobis distance.
name: mhd
regime: nll
weight: 10.0
