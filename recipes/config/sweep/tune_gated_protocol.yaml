# @package _global_
# The gated learner's tuning protocol, shared by its four steps (sweep/tune_gated*.yaml): EBNN's
# learner (LOB*, its tuned e_max) with planner/gated.yaml, whose defaults hold what the earlier
# steps kept; scored like EBNN's own step, Dyna's and the lookahead's: the mean over theories 13,
# 202 and 8192, validation starts, tuning seeds 100-102, 60 episodes. Each step's file adds only
# its own grid (and fixes what a later step tunes), so no step sweeps another's settings again.
defaults:
  - override /hydra/launcher: joblib
  - override /planner: gated
episodes: 60
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: lob
hydra:
  sweeper:
    params:
      theory_size: 13,202,8192
      seed: 100,101,102
