# @package _global_
# The noisy model-based study's planners (see mb_noisy.yaml): planner=dyna or planner=lookahead
# on the command line, with the settings tuned on the noiseless task.
#   python recipes/train.py -m +sweep=mb_noisy_planner planner=dyna planner.rollouts=K planner.horizon=H
defaults:
  - mb_noisy
hydra:
  sweeper:
    params:
      weighting: none
