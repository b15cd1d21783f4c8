# @package _global_
# The tuning protocol, step 2 for the neural Q: EBNN's own setting, the slope loss's weight
# (slope_coef), scored by the mean over a weak, a middle and the best theory; LOB*'s e_max is the
# local quadratic learner's (sweep/tune_ebnn.yaml): it is about the theory, not the learner.
#   python recipes/train.py -m +sweep=tune_mlp_ebnn
defaults:
  - override /hydra/launcher: joblib
  - override /learner: mlp
episodes: 100
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: lob
hydra:
  sweep:
    dir: multirun/tune_mlp_ebnn
    subdir: slope_coef_${learner.slope_coef}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      learner.slope_coef: 0.1,1.0,10.0
      theory_size: 13,202,8192
      seed: 100,101,102
