# @package _global_
# Curvature targets, neural Q: the curvature loss's weight (curvature_coef), with the neural EBNN's
# own tuning budget and protocol (sweep/tune_mlp_ebnn.yaml: 3 settings, a weak, a middle and the
# best theory, validation starts, seeds 100-102, 100 episodes). The kept value goes into
# config/learner/mlp_curvature.yaml.
#   python recipes/train.py -m +sweep=tune_mlp_curvature
defaults:
  - override /hydra/launcher: joblib
  - override /learner: mlp_curvature
episodes: 100
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: lob
hydra:
  sweep:
    dir: multirun/tune_mlp_curvature
    subdir: curvature_coef_${learner.curvature_coef}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      learner.curvature_coef: 0.001,0.01,0.1
      theory_size: 13,202,8192
      seed: 100,101,102
