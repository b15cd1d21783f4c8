# @package _global_
# The ablation: EBNN-TD3 with the strong theory and state slopes only (no action slopes).
ebnn:
  enabled: true
  theory_size: 16384
  action_slope_coef: 0
