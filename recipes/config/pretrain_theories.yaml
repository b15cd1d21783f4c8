# Train the nine domain theories and write recipes/results/fig3c.{csv,png}.
#   python recipes/pretrain_theories.py [theory.sizes=[5,80,1286]] [overwrite=true] [retrain=true]
defaults:
  - task: navigation
  - theory: default
  - _self_
overwrite: false     # replace the Fig. 3c (fig3c.csv/.png) in results_dir; refused without it
retrain: false       # retrain theories that already exist in theory.dir (or ship with the package)
ship: false          # copy them into recipes/shipped_theories/<hash>/ (what a fresh machine loads)
results_dir: recipes/results
progress: true
hydra:
  run:
    dir: outputs/pretrain/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
