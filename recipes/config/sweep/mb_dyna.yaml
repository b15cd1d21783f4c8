# @package _global_
# The model-based study (recipes/studies/model_based/study.sh): Dyna with its tuned rollouts and horizon on all
# nine theories, 5 seeds, the Fig. 4 budget and test starts. EBNN (LOB*, uniform) and the
# inductive learner come from the Fig. 4 sweep; sweep/mb_uniform_middle.yaml adds uniform
# weights for the seven middle theories, sweep/mb_lookahead.yaml the lookahead planner.
#   python recipes/train.py -m +sweep=mb_dyna planner.rollouts=K planner.horizon=H
defaults:
  - fig4
  - override /planner: dyna
hydra:
  sweep:
    dir: multirun/model_based
    subdir: ${learner.name}/${planner.name}/${weighting}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      theory_size: 5,13,32,80,202,510,1286,3243,8192
      weighting: none
      seed: range(5)
