# @package _global_
# Study A with Dyna: the refined theory also imagines (planner=dyna with its tuned settings on the
# command line), the same four theories, 5 seeds; the frozen-theory Dyna runs are the model-based study's.
#   python recipes/train.py -m +sweep=lifelong_dyna planner.rollouts=K planner.horizon=H
defaults:
  - lifelong
  - override /planner: dyna
hydra:
  sweeper:
    params:
      weighting: none
      seed: range(5)
