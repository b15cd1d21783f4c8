# @package _global_
# The tuning protocol (Eimer et al. 2023), step 1: the shared inductive settings (neighbourhood
# and ridge of the local quadratic Q) on the inductive learner itself, on validation starts only,
# with tuning seeds disjoint from the reporting seeds (0-9). EBNN inherits the winner (its
# learner config group is the same); its own setting is tuned by sweep/tune_ebnn.yaml over as
# many settings (6 here, 6 there).
#   python recipes/train.py -m +sweep=tune_inductive
defaults:
  - override /hydra/launcher: joblib
episodes: 60
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: none
hydra:
  sweep:
    dir: multirun/tune_inductive
    subdir: k_${learner.inductive_neighbours}/ridge_${learner.ridge}/seed_${seed}
  sweeper:
    params:
      learner.inductive_neighbours: 9,20,40
      learner.ridge: 0.01,0.1
      seed: 100,101,102
