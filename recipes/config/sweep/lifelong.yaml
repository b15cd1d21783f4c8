# @package _global_
# Lifelong EBNN, study A (recipes/studies/lifelong/study.sh): the theory refined online from the control
# episodes, for the three weakest theories and the best, LOB*, 10 seeds, the Fig. 4 budget and
# test starts. The frozen theories' runs are the Fig. 4 sweep's (sweep/lifelong_frozen.yaml adds
# seeds 5-9 for the two theories Fig. 4 ran with 5).
#   python recipes/train.py -m +sweep=lifelong
defaults:
  - fig4
  - override /refinement: online
hydra:
  sweep:
    dir: multirun/lifelong
    subdir: ${learner.name}/${refinement.name}/${planner.name}/${weighting}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      theory_size: 5,13,32,8192
      weighting: lob
      seed: range(10)
