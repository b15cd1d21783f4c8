# Aggregate sweep run directories into the paper's Fig. 4 (recipes/studies/fig4/study.sh runs the whole study).
#   python recipes/studies/fig4/report.py [sweep_dirs=[multirun/fig4]] [results_dir=outputs/results]
#   python recipes/studies/fig4/report.py results_dir=recipes/results overwrite=true   # replace the committed results
#   python recipes/studies/fig4/report.py curves_csv=recipes/results/fig4_curves.csv   # headline.md alone, from per-run curves
#   python recipes/studies/fig4/report.py curves_csv=recipes/results/fig4_curves.csv figures=true overwrite=true   # and the figures
sweep_dirs: [multirun/fig4]
tuning_dirs:                # validation-start tuning sweeps, tabulated in summary.md
  - multirun/tune_inductive
  - multirun/tune_ebnn
  - multirun/tune_mlp_inductive
  - multirun/tune_mlp_ebnn
results_dir: recipes/results
curves_csv: null            # per-run curves CSV(s), one path or a list: write headline.md from them alone
figures: false              # with curves_csv: the Fig. 4 figures too
overwrite: false            # never replace the results in results_dir unless asked to
fig3c: recipes/results/fig3c.csv
window: 3                   # centred window (evaluation points) for 'episodes to x%', as the paper did
reps: 2000                  # stratified-bootstrap repetitions (rliable)
notes:                      # appended to summary.md: the rule (the settings used are read from the runs)
  - "Tuning (Eimer et al. 2023): the shared inductive settings are tuned on the inductive learner and inherited by EBNN (local quadratic: neighbourhood x ridge, 6 settings; neural: learning rate, 3 settings); EBNN's own setting is then tuned on the mean over a weak (13/action), a middle (202) and the best theory (8192) (local quadratic: LOB*'s e_max, 6 settings; neural: slope_coef, 3 settings, with the e_max the local quadratic step kept). Validation starts only, tuning seeds 100-102 (reporting seeds 0-9), 60 episodes (local quadratic) or 100 (neural); each step keeps the setting with the largest mean success over the curve. recipes/studies/fig4/study.sh runs the steps in order, each with the previous steps' winners."
  - "Reporting: 10 seeds for the weakest and the best theory (LOB* and uniform) and the inductive learner, 5 seeds for the seven middle theories (LOB* only); test starts; budget 120 episodes (local quadratic) and 150 (neural)."
hydra:
  run:
    dir: outputs/fig4/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
