# @package _global_
# Table III (tp_result): the four architectures × NLL / CDF × four datasets, in-distribution,
# each model then planned with the uncertainty-aware MPC on the dataset's scenarios, under the
# paper and the strict protocol (study.protocols). Beyond the paper (tables tp_recal,
# tp_online): the NLL cells recalibrated after training (scale, isotonic, conformal; no
# training; side runs of the cell's run), NLL and CDF planned with the adaptive conformal
# level in the loop (aci), and the CDF loss on the confidence-level grid (cdf_level).
study:
  plan: true
  recalibrations: [scale, isotonic, conformal]
  online: [aci]               # NLL + ACI and CDF + ACI (planning.sim.calibration=aci)
hydra:
  sweeper:
    params:
      model: vlstm,slstm,social_stgcnn,dstigcn
      loss: nll,cdf,cdf_level
      data: eth,hotel,univ,zara
