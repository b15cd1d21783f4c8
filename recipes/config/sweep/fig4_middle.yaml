# @package _global_
# Fig. 4's seven middle theories, LOB*, 5 seeds (the two ends have 10: sweep/fig4.yaml).
defaults:
  - fig4
hydra:
  sweeper:
    params:
      theory_size: 13,32,80,202,510,1286,3243
      weighting: lob
      seed: range(5)
