# @package _global_
# MAGE-TD3 (D'Oro & Jaśkowski 2020): the TD error's action gradient through the strong theory.
ebnn:
  enabled: false
  theory_size: 16384
mage:
  enabled: true
