# @package _global_
# The neural Q with a curvature loss (learner=mlp_curvature, LOB*): the weakest and the best theory x
# 10 seeds; the middle theories in sweep/mlp_curvature_middle.yaml. Fig. 4's neural budget (150 episodes).
#   python recipes/train.py -m +sweep=mlp_curvature
defaults:
  - curvature
  - override /learner: mlp_curvature
episodes: 150
