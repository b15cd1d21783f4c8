# @package _global_
# Lifelong EBNN, study B: transfer to new tasks. The four variants in config/task (goal and
# obstacle moved), each with its own test starts, learned from scratch by the inductive learner and
# by EBNN with the best theory trained once on the original task (theory.task={}: the local view's
# dynamics do not depend on where the goal is), 5 seeds; refinement on in sweep/transfer_refined.yaml.
#   python recipes/train.py -m +sweep=transfer
defaults:
  - fig4
theory:
  task: {}
hydra:
  sweep:
    dir: multirun/transfer
    subdir: ${hydra:runtime.choices.task}/${learner.name}/${refinement.name}/${weighting}/seed_${seed}
  sweeper:
    params:
      task: goal_nw,goal_sw,goal_se,moved_obstacle
      theory_size: 8192
      weighting: lob,none
      seed: range(5)
