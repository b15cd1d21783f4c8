# The model-based study's report (recipes/studies/model_based/study.sh runs the whole study):
#   python recipes/studies/model_based/report.py [results_dir=outputs/results] [overwrite=true]
#   python recipes/studies/model_based/report.py curves_csv=recipes/results/model_based_curves.csv overwrite=true   # the figure alone
defaults:
  - task: navigation
  - theory: default
  - _self_
fig4_dirs: [multirun/fig4]                   # EBNN (LOB*), the ends' uniform runs, the inductive learner
sweep_dirs: [multirun/model_based]           # Dyna, lookahead, uniform middle, neural planners (today's code)
noisy_dirs: [multirun/model_based_noisy]     # everything under actuation noise
results_dir: recipes/results
curves_csv: null                             # model_based_curves.csv: redraw model_based.png from it alone
overwrite: false
fig3c: recipes/results/fig3c.csv             # held-out errors of the theories (x axis)
noisy_fig3c: recipes/results/noisy/fig3c.csv
noise: 0.2                                   # the noisy runs' task.actuation_noise (their theories' task)
window: 3
reps: 2000
planning_depths: [1, 2, 3]                   # the pure-planning limit: lookahead with a zero Q
planning_terminal_reward: 0.5
gamma: 0.8
test_starts: 100
test_seed: 0
hydra:
  run:
    dir: outputs/model_based/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
