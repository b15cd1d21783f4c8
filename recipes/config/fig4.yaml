# Aggregate sweep run directories into recipes/results/fig4*.
#   python recipes/fig4.py [sweep_dirs=[multirun/fig4]] [results_dir=recipes/results]
sweep_dirs: [multirun/fig4]
tuning_dirs: []             # validation-start tuning sweeps, tabulated in summary.md
results_dir: recipes/results
fig3c: recipes/results/fig3c.csv
window: 3                   # centred window (evaluation points) for the curves, as the paper did
reps: 2000                  # stratified-bootstrap repetitions (rliable)
notes:                      # appended to summary.md: the rule (the settings used are read from the runs)
  - "Rule (Eimer et al. 2023): the shared inductive settings (neighbourhood, ridge) are tuned on the inductive learner (sweep/tune_inductive.yaml) and inherited by EBNN; EBNN's own e_max is tuned on the mean over a weak, a middle and the best theory (sweep/tune_ebnn.yaml); both on validation starts only, with tuning seeds 100-102 disjoint from the reporting seeds, the same number of settings (6) each; each keeps the setting with the largest mean success over the curve."
hydra:
  run:
    dir: outputs/fig4/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
