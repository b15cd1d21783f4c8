# Aggregate sweep run directories into recipes/results/fig4*.
#   python recipes/fig4.py [sweep_dirs=[multirun/fig4]] [results_dir=recipes/results]
sweep_dirs: [multirun/fig4]
tuning_dirs: []             # validation-start tuning sweeps, tabulated in summary.md
results_dir: recipes/results
fig3c: recipes/results/fig3c.csv
window: 3                   # centred window (evaluation points) for the curves, as the paper did
reps: 2000                  # stratified-bootstrap repetitions (rliable)
notes:                      # appended to summary.md: how the settings were chosen
  - "Rule: each learner keeps the setting with the largest mean success over its curve on the validation starts (seed 0, 60 episodes, most accurate theory); test starts are used only for the reported curves."
  - "Tried for the local quadratic Q: inductive_neighbours and ridge as tabulated below (EBNN picked 5 and 0.01, the inductive learner 40 and 0.1); l = 3 neighbours with slopes, as in the paper, for both."
  - "Not tuned, the same for every learner: exploration (epsilon 0.3 to 0.02 over 40 episodes), one replay sweep per episode, the theory's e_max = 2 (picked on validation starts earlier), and for the neural Q its learning rate (1e-3), 20 updates per sweep, 16 x 8 slices, soft target updates (tau 0.05)."
  - "The tuning grid was not identical for the two: EBNN was not tried with 25 or 40 neighbours, the inductive learner not with 3."
hydra:
  run:
    dir: outputs/fig4/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
