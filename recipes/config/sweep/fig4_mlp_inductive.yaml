# @package _global_
# The neural inductive learner (slopes off), the baseline of sweep/fig4_mlp.yaml.
defaults:
  - fig4_mlp
hydra:
  sweeper:
    params:
      theory_size: 8192
      weighting: none
      seed: 0,1,2
