# @package _global_
# EBNN with curvature targets (learner=local_quadratic_curvature, LOB*): the weakest and the best
# theory x 10 seeds here, the seven middle theories x 5 in sweep/curvature_middle.yaml; the neural Q
# in sweep/mlp_curvature*.yaml. Fig. 4's protocol and budgets (sweep/fig4.yaml), its own sweep
# directory: recipes/studies/curvature/report.py sets it against Fig. 4's slopes-only and inductive runs.
#   python recipes/train.py -m +sweep=curvature
defaults:
  - fig4
  - override /learner: local_quadratic_curvature
hydra:
  sweep:
    dir: multirun/curvature
  sweeper:
    params:
      theory_size: 5,8192
      weighting: lob
      seed: range(10)
