# @package _global_
# dm_control's point_mass (easy): each action repeated 8 control steps (125 actions an episode),
# scored by the return (at most 1,000). Its study's budget (TD3 finds the target after some 30,000
# frames where it does), checkpoints every 2,500 frames (a killed run resumes exactly with
# checkpoint.resume=true), and below the settings its tuning kept
# (recipes/results/continuous_point_mass/continuous.md; the study's tuning steps write them here).
env:
  name: point_mass
  frame_skip: 8
collector:
  total_frames: 50_000
logger:
  eval_iter: 2_500
  eval_episodes: 10
checkpoint:
  every: 2_500
# kept by the tuning (every setting tried: recipes/results/continuous_point_mass/continuous.md)
optim:
  lr: 0.0003                  # TD3's, inherited by every method swapped into it
ebnn:
  slope_coef: 0.1
dyna:
  real_fraction: 0.1
mage:
  td_coef: 5.0
