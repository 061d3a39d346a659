# @package _global_
# The fidelity study's cells (profile=fidelity; the cells themselves are listed in
# configs/profile/fidelity.yaml, reproduce.stages): each planned under both protocols with its
# NLL + scaling row beside it, and its readings' side evaluations (last.ckpt, dropout) done in
# the cell, while last.ckpt is still on the machine.
study:
  plan: true
  recalibrations: [scale]   # + conformal and the online rows in their own stage (the profile's)
  readings: true
