# @package _global_
# The model-based study: 5 seeds of the inductive local quadratic learner rerun with this study's
# code (the report takes the inductive learner from the Fig. 4 sweep): they time it beside the
# planners, and their curves must equal the Fig. 4 runs of the same seeds (the report checks).
defaults:
  - mb_uniform_middle
hydra:
  sweeper:
    params:
      theory_size: 8192
      weighting: none
      seed: range(5)
