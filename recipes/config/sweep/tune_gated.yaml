# @package _global_
# The gated learner's tuning: its trust's two errors, e_gate (trust_error, trusted no
# more) x e_full (full_trust_error, trusted fully), 6 settings as EBNN's e_max, Dyna and the
# lookahead got, on EBNN's learner (LOB*, its tuned e_max) with the lookahead's and Dyna's tuned
# settings (planner/gated.yaml), scored like them: the mean over theories 13, 202 and 8192,
# validation starts, tuning seeds 100-102, 60 episodes. The grid spans the mean E2 errors of the
# real steps (20-episode probes: theory 5 0.39, 13 0.34, 202 0.19, 8192 0.10; medians 0.28 / 0.18
# / 0.09 / 0.04), down to gates stricter than the untuned pilot's (e_gate 0.2, e_full 0.05), which
# trusted the 5-example theory in places and fell below EBNN there. Kept 0.2 / 0.05
# (every setting tried: recipes/results/model_based_tuning.md).
#   python recipes/train.py -m +sweep=tune_gated
defaults:
  - tune_gated_protocol
planner:
  terminal_trust_error: null   # this step tunes the per-state trust alone; the terminal factor is the next step
  prior_trust: 0.0             # and the prior trust the third (sweep/tune_gated_prior.yaml)
  trust_measure: error         # and the measure the fourth (sweep/tune_gated_measure.yaml)
hydra:
  sweep:
    dir: multirun/tune_gated
    subdir: egate_${planner.trust_error}_efull_${planner.full_trust_error}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      planner.trust_error: 0.1,0.2,0.4
      planner.full_trust_error: 0.02,0.05
