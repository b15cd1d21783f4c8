# Aggregate sweep run directories into recipes/results/fig4*.
#   python recipes/fig4.py [sweep_dirs=[multirun/fig4]] [results_dir=recipes/results]
sweep_dirs: [multirun/fig4]
tuning_dirs: []             # validation-start tuning sweeps, tabulated in summary.md
results_dir: recipes/results
fig3c: recipes/results/fig3c.csv
window: 3                   # trailing window (evaluation points) for the curves, as the paper did
reps: 2000                  # stratified-bootstrap repetitions (rliable)
hydra:
  run:
    dir: outputs/fig4/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
