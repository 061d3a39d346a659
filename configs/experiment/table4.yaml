# @package _global_
# Table IV (tp_ood): DSTIGCN × NLL / CDF, in-distribution beside leave-one-out.
hydra:
  sweeper:
    params:
      model: dstigcn
      loss: nll,cdf
      split: in_distribution,leave_one_out
      data: eth,hotel,univ,zara
