# @package _global_
# The model-based study's tuning, Dyna (recipes/studies/model_based/study.sh): imagined rollouts per real
# episode x their horizon, 6 settings (as many as EBNN's own e_max got in sweep/tune_ebnn.yaml),
# on the learner Dyna trains (the inductive local quadratic Q, weighting=none, with its tuned
# shared settings), scored like EBNN's step: the mean over a weak (13), a middle (202) and the
# best theory (8192); validation starts, tuning seeds 100-102, 60 episodes.
#   python recipes/train.py -m +sweep=tune_dyna
defaults:
  - override /hydra/launcher: joblib
  - override /planner: dyna
episodes: 60
evaluation:
  split: validation
logging:
  rerun: false
progress: false
weighting: none
hydra:
  sweep:
    dir: multirun/tune_dyna
    subdir: k_${planner.rollouts}_h_${planner.horizon}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      planner.rollouts: 2,4,8
      planner.horizon: 3,8
      theory_size: 13,202,8192
      seed: 100,101,102
