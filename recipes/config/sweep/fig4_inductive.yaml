# @package _global_
# The purely inductive learner of Fig. 4 (the bold grey line), same settings, slopes off.
defaults:
  - fig4
hydra:
  sweeper:
    params:
      theory_size: 8192
      weighting: none
      seed: 0,1,2
