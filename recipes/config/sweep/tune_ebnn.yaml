# @package _global_
# The tuning protocol, step 2: EBNN's own setting, LOB*'s e_max (max_prediction_error), scored by
# the mean over a weak (13 examples; the weakest, 5, is left to the report), a middle and the best
# theory so that it serves all nine; validation starts, tuning seeds disjoint from the reporting
# seeds, as many settings as step 1 (6).
#   python recipes/train.py -m +sweep=tune_ebnn
defaults:
  - override /hydra/launcher: joblib
episodes: 60
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: lob
hydra:
  sweep:
    dir: multirun/tune_ebnn
    subdir: emax_${explain.max_prediction_error}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      explain.max_prediction_error: 0.25,0.5,1.0,2.0,4.0,8.0
      theory_size: 13,202,8192
      seed: 100,101,102
