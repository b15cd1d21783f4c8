# @package _global_
# The continuous navigation task (envs.navigation.reach_continuous): the discrete task's arena with
# real-valued moves, 50-step episodes, scored by the success rate from the test starts. Its study's
# budget, and below the settings its tuning kept (recipes/results/continuous/continuous.md; the
# study's tuning steps write them here).
env:
  name: navigation
  frame_skip: 1
collector:
  total_frames: 10_000
logger:
  eval_iter: 1_000
  eval_episodes: 20
# kept by the tuning (every setting tried: recipes/results/continuous/continuous.md)
optim:
  lr: 0.001                   # TD3's, inherited by every method swapped into it
ebnn:
  slope_coef: 0.3
dyna:
  real_fraction: 0.25
mage:
  td_coef: 1.0
