# @package _global_
# The gated learner's third tuning step: its prior trust c₀ (planner.prior_trust, the
# trust before anything has been measured), 3 settings, with the trust and the terminal factor as
# the first two steps kept them (planner/gated.yaml's defaults), scored alike: the mean over
# theories 13, 202 and 8192, validation starts, tuning seeds 100-102, 60 episodes. c₀ = 0 is the
# second step's kept learner (its runs repeated here to score the comparison).
#   python recipes/train.py -m +sweep=tune_gated_prior
defaults:
  - tune_gated_protocol
planner:
  trust_measure: error        # the fourth step tunes it
hydra:
  sweep:
    dir: multirun/tune_gated_prior
    subdir: prior_${planner.prior_trust}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      planner.prior_trust: 0.0,0.5,1.0
