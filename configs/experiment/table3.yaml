# @package _global_
# Table III (tp_result): the four architectures × NLL / CDF × four datasets, in-distribution,
# each model then planned with the uncertainty-aware MPC on the dataset's scenarios, under the
# paper and the strict protocol (study.protocols).
study:
  plan: true
hydra:
  sweeper:
    params:
      model: vlstm,slstm,social_stgcnn,dstigcn
      loss: nll,cdf
      data: eth,hotel,univ,zara
