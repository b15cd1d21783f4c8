# @package _global_
# Dyna-TD3: TD3 on batches mixing real and imagined transitions through the strong theory.
ebnn:
  enabled: false
  theory_size: 16384
dyna:
  enabled: true
