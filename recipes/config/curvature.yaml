# Aggregate the curvature study (recipes/studies/curvature/study.sh runs the whole study).
#   python recipes/studies/curvature/report.py [sweep_dirs=[multirun/curvature]] [results_dir=outputs/results]
#   python recipes/studies/curvature/report.py results_dir=recipes/results overwrite=true   # replace the committed results
sweep_dirs: [multirun/curvature]
baseline_curves: recipes/results/fig4_curves.csv   # Fig. 4's slopes-only and inductive runs (or a Fig. 4 sweep directory)
tuning_dirs:                # validation-start tuning sweeps, tabulated in curvature.md
  - multirun/tune_curvature
  - multirun/tune_mlp_curvature
results_dir: recipes/results
overwrite: false            # never replace the results in results_dir unless asked to
fig3c: recipes/results/fig3c.csv
window: 3                   # centred window (evaluation points) for 'episodes to 80%', as Fig. 4's report
reps: 2000                  # stratified-bootstrap repetitions (rliable)
notes:
  - "Tuning: the new setting alone, curvature_coef, with EBNN's own budget for its own setting (local quadratic: 6 settings, as LOB*'s e_max had; neural: 3, as slope_coef had), on the mean over a weak (13/action), a middle (202) and the best theory (8192); validation starts, tuning seeds 100-102, 60 episodes (local quadratic) or 100 (neural). Every other setting is the one Fig. 4's tuning kept, so curvature is the only difference from the slopes-only runs. The kept value is written into config/learner/local_quadratic_curvature.yaml and mlp_curvature.yaml."
  - "Reporting: Fig. 4's: LOB*, 10 seeds for the weakest and the best theory, 5 for the seven middle ones; test starts; 120 episodes (local quadratic) and 150 (neural). The slopes-only and inductive runs are Fig. 4's committed ones (fig4_curves.csv), which the current code reproduces (a run recomputed gives its committed curve exactly)."
  - "Curvature targets: the Hessian of the explained λ-return (docs/curvature.md), weighted by C_t² (LOB*'s slope weight squared: a curvature target uses each step's model twice)."
hydra:
  run:
    dir: outputs/curvature/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
