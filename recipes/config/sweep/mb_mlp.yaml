# @package _global_
# The model-based study, neural Q: a planner (planner=dyna or planner=lookahead on the command
# line, with its tuned settings) on the weakest and the best theory, 5 seeds, the neural budget.
#   python recipes/train.py -m +sweep=mb_mlp planner=dyna planner.rollouts=K planner.horizon=H
defaults:
  - mb_dyna
  - override /learner: mlp
episodes: 150
hydra:
  sweeper:
    params:
      theory_size: 5,8192
