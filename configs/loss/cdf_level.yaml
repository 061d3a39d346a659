# The CDF loss on the confidence-level grid (beyond the paper): the study's "CDF, level grid" row.
defaults:
  - cdf
  - _self_
name: cdf_level
grid: level
