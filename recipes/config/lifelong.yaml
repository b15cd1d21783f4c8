# Lifelong EBNN's report (recipes/studies/lifelong/study.sh runs the studies first):
#   python recipes/studies/lifelong/report.py [results_dir=outputs/results] [overwrite=true]
fig4_dirs: [multirun/fig4]              # frozen theories (LOB*), the inductive learner, the original task
lifelong_dirs: [multirun/lifelong]      # study A: refined online, seeds 5-9 of 13 and 32 frozen, Dyna refined
model_based_dirs: [multirun/model_based]   # Dyna with frozen theories
transfer_dirs: [multirun/transfer]      # study B: the four task variants
results_dir: recipes/results
overwrite: false
fig3c: recipes/results/fig3c.csv        # the frozen theories' held-out errors
weak_theories: [5, 13, 32, 8192]        # study A: the three weakest and the best
reference_theory: 202                   # "ends near the 202-example theory": its frozen error, drawn beside
error_episodes: [10, 30, 60]            # the refined theory's error is reported after these episodes
window: 3
reps: 2000
hydra:
  run:
    dir: outputs/lifelong/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
