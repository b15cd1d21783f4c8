# @package _global_
# The model-based study: EBNN with uniform slope weights on the seven middle theories, 5 seeds
# (Fig. 4 ran uniform weights for the two ends only).
defaults:
  - fig4
hydra:
  sweep:
    dir: multirun/model_based
    subdir: ${learner.name}/${planner.name}/${weighting}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      theory_size: 13,32,80,202,510,1286,3243
      weighting: uniform
      seed: range(5)
