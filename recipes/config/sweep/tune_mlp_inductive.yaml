# @package _global_
# The tuning protocol, step 1 for the neural Q: its shared inductive setting (the learning rate)
# on the neural inductive learner, validation starts, tuning seeds 100-102; EBNN inherits it and
# tunes its own setting (slope_coef, sweep/tune_mlp_ebnn.yaml) over as many settings (3).
#   python recipes/train.py -m +sweep=tune_mlp_inductive
defaults:
  - override /hydra/launcher: joblib
  - override /learner: mlp
episodes: 100
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: none
hydra:
  sweep:
    dir: multirun/tune_mlp_inductive
    subdir: lr_${learner.lr}/seed_${seed}
  sweeper:
    params:
      learner.lr: 0.0003,0.001,0.003
      seed: 100,101,102
