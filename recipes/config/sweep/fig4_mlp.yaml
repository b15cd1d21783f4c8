# @package _global_
# The neural path (the paper's footnote 3): Tangent Prop with the best and the weakest theory
# against the neural inductive learner (sweep/fig4_mlp_inductive.yaml).
defaults:
  - fig4
  - override /learner: mlp
hydra:
  sweeper:
    params:
      theory_size: 5,8192
      weighting: lob
      seed: 0,1,2
