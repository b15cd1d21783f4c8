# @package _global_
# EBNN-TD3 with the weakest theory (64 transitions): what LOB* must keep from misleading it.
ebnn:
  enabled: true
  theory_size: 64
