# @package _global_
# The gated learner on all nine theories, EBNN's learner (LOB*) with its tuned trust
# (sweep/tune_gated.yaml), 5 seeds, the Fig. 4 budget and test starts; sweep/mb_gated_ends.yaml
# adds seeds 5-9 at the weakest and the best theory.
#   python recipes/train.py -m +sweep=mb_gated planner.trust_error=E planner.full_trust_error=F
defaults:
  - mb_dyna
  - override /planner: gated
hydra:
  sweeper:
    params:
      weighting: lob
