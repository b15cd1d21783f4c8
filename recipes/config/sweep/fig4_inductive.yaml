# @package _global_
# The purely inductive learner of Fig. 4 (the bold grey line), same settings, slopes off.
defaults:
  - fig4
learner:                    # the inductive learner's best setting on the validation starts
  inductive_neighbours: 40
  ridge: 0.1
hydra:
  sweeper:
    params:
      theory_size: 8192
      weighting: none
      seed: 0,1,2
