# @package _global_
# Table II (tp_mhd): SLSTM trained with NLL, NLL + MHD and the CDF loss, in-distribution.
hydra:
  sweeper:
    params:
      model: slstm
      loss: nll,mhd,cdf
      data: eth,hotel,univ,zara
