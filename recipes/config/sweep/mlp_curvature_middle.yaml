# @package _global_
# The neural Q with a curvature loss, the seven middle theories, LOB*, 5 seeds.
defaults:
  - mlp_curvature
hydra:
  sweeper:
    params:
      theory_size: 13,32,80,202,510,1286,3243
      weighting: lob
      seed: range(5)
