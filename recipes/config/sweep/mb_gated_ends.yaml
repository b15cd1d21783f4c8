# @package _global_
# sweep/mb_gated.yaml's seeds 5-9 at the weakest and the best theory (10 seeds at the ends, as
# the Fig. 4 sweep has there).
#   python recipes/train.py -m +sweep=mb_gated_ends planner.trust_error=E planner.full_trust_error=F
defaults:
  - mb_gated
hydra:
  sweeper:
    params:
      theory_size: 5,8192
      seed: range(5,10)
