# @package _global_
# The four appendix tables: every architecture × NLL / CDF × four datasets, in-distribution
# (the same cells as Table III: already finished cells are skipped).
hydra:
  sweeper:
    params:
      model: vlstm,slstm,social_stgcnn,dstigcn
      loss: nll,cdf
      data: eth,hotel,univ,zara
