# @package _global_
# How the reported settings were picked: the learner's neighbourhood and ridge on the
# *validation* starts (never the test starts), seed 0, 60 episodes, most accurate theory; each
# learner (EBNN and the purely inductive one) keeps its own best mean success over the curve.
#   python recipes/train.py -m +sweep=tune_validation
defaults:
  - override /hydra/launcher: joblib
episodes: 60
evaluation:
  split: validation
logging:
  rerun: false
progress: false
hydra:
  sweep:
    dir: multirun/tune
    subdir: ${weighting}/k_${learner.inductive_neighbours}/ridge_${learner.ridge}
  sweeper:
    params:
      weighting: none,lob
      learner.inductive_neighbours: 3,5,9,15,25,40
      learner.ridge: 0.01,0.1
  launcher:
    n_jobs: 2
