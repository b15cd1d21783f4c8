# @package _global_
# The gated learner's second tuning step: its terminal factor (planner.terminal_trust_error
# 1, the error of a reward head that predicts nothing where the reward is ±1) x e_T,full, 3 settings,
# with the trust's two errors as sweep/tune_gated.yaml kept them (planner/gated.yaml's), scored
# alike: the mean over theories 13, 202 and 8192, validation starts, tuning seeds 100-102, 60
# episodes. The factor off is the first step's kept setting (its runs score the comparison).
#   python recipes/train.py -m +sweep=tune_gated_terminal
# (the first step's kept trust is planner/gated.yaml's: recipes/studies/tuned.py --write put it there)
defaults:
  - tune_gated_protocol
planner:
  prior_trust: 0.0             # the third step tunes it
  trust_measure: error         # the fourth step tunes it
hydra:
  sweep:
    dir: multirun/tune_gated_terminal
    subdir: eT_${planner.terminal_trust_error}_eTfull_${planner.terminal_full_trust_error}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      planner.terminal_trust_error: 1.0
      planner.terminal_full_trust_error: 0.25,0.5,0.75
