# @package _global_
# The purely inductive learner of Fig. 4 (the bold grey line), same settings, slopes off, 10 seeds.
defaults:
  - fig4
hydra:
  sweeper:
    params:
      theory_size: 8192
      weighting: none
      seed: range(10)
