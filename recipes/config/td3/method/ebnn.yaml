# @package _global_
# EBNN-TD3: EBNNTD3Loss (TD3 plus LOB*-weighted state and action slopes) with the strong theory
# (16,384 transitions), explained on buffer writes.
ebnn:
  enabled: true
  theory_size: 16384
