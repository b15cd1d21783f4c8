# @package _global_
# The neural inductive learner (slopes off), the baseline of sweep/fig4_mlp.yaml, 10 seeds.
defaults:
  - fig4_mlp
hydra:
  sweeper:
    params:
      theory_size: 8192
      weighting: none
      seed: range(10)
