# @package _global_
# The model-based study under motion noise (the paper's open question c): the task's actuation
# noise at 0.2 (each move's length x (1 + N(0, 0.2²)) and its turn + N(0, 0.2²) rad: over the
# ~10 moves to the goal the position spreads by about the goal's radius, so an open-loop plan
# misses), theories retrained on the noisy task, the weakest and the best; EBNN (LOB*, uniform)
# and the inductive learner here, the planners with sweep/mb_noisy_planner.yaml. 5 seeds.
#   python recipes/pretrain_theories.py +task.actuation_noise=0.2 'theory.sizes=[5,8192]' results_dir=recipes/results/noisy
#   python recipes/train.py -m +sweep=mb_noisy
defaults:
  - fig4
task:
  actuation_noise: 0.2
hydra:
  sweep:
    dir: multirun/model_based_noisy
    subdir: ${learner.name}/${planner.name}/${weighting}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      theory_size: 5,8192
      weighting: lob,uniform,none
      seed: range(5)
