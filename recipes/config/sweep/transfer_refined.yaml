# @package _global_
# Study B with the original task's theory refined online in each new task (see transfer.yaml).
defaults:
  - transfer
  - override /refinement: online
hydra:
  sweeper:
    params:
      weighting: lob
