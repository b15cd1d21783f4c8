# @package _global_
# TorchRL's own TD3 (TD3Loss), the recipe's loop unchanged.
ebnn:
  enabled: false
