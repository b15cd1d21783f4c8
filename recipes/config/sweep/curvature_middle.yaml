# @package _global_
# EBNN with curvature targets, the seven middle theories, LOB*, 5 seeds (sweep/curvature.yaml: the ends).
defaults:
  - curvature
hydra:
  sweeper:
    params:
      theory_size: 13,32,80,202,510,1286,3243
      weighting: lob
      seed: range(5)
