# @package _global_
# The model-based study's tuning, lookahead: the search depth x the predicted reward that ends a
# branch, 6 settings (as many as EBNN's e_max and Dyna got). Depth 3 is left out: it costs 125
# leaves per state on every step, about 5x depth 2 (tests/benchmarks/bench_planners.py), more
# than the rest of the study together. Same learner, theories, seeds and starts as tune_dyna.
#   python recipes/train.py -m +sweep=tune_lookahead
defaults:
  - override /hydra/launcher: joblib
  - override /planner: lookahead
episodes: 60
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: none
hydra:
  sweep:
    dir: multirun/tune_lookahead
    subdir: depth_${planner.depth}_r_${planner.terminal_reward}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      planner.depth: 1,2
      planner.terminal_reward: 0.25,0.5,0.75
      theory_size: 13,202,8192
      seed: 100,101,102
