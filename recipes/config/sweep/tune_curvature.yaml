# @package _global_
# Curvature targets (the paper's open question d), local quadratic Q: the new setting's tuning, the
# curvature term's weight (curvature_coef), with EBNN's own tuning budget and protocol
# (sweep/tune_ebnn.yaml: 6 settings, a weak, a middle and the best theory, validation starts, seeds
# 100-102, 60 episodes); everything else as kept for EBNN. The kept value goes into
# config/learner/local_quadratic_curvature.yaml.
#   python recipes/train.py -m +sweep=tune_curvature
defaults:
  - override /hydra/launcher: joblib
  - override /learner: local_quadratic_curvature
episodes: 60
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: lob
hydra:
  sweep:
    dir: multirun/tune_curvature
    subdir: curvature_coef_${learner.curvature_coef}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      learner.curvature_coef: 0.01,0.03,0.1,0.3,1.0,3.0
      theory_size: 13,202,8192
      seed: 100,101,102
