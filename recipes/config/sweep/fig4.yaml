# @package _global_
# The paper's Fig. 4 grid: nine theories x {lob, uniform} x seeds, plus the inductive learner.
#   python recipes/train.py -m +sweep=fig4                        # local processes (joblib)
#   python recipes/train.py -m +sweep=fig4 hydra/launcher=ray     # a Ray cluster (hydra-ray-launcher)
#   python recipes/train.py -m +sweep=fig4 hydra/launcher=submitit_slurm   # SLURM (hydra-submitit-launcher)
# The inductive learner (weighting=none) does not read its theory, so its runs are repeated per
# theory by the grid only in name: fig4.py treats all of them as one condition. To save its
# cost, the grid puts `none` beside `lob` and `uniform` for the most accurate theory only
# (sweep/fig4_inductive.yaml).
defaults:
  - override /hydra/launcher: joblib
episodes: 120
# The learner's settings are its config group's, shared by EBNN and the inductive learner.
logging:
  rerun: false
progress: false
hydra:
  sweep:
    dir: multirun/fig4
    subdir: ${learner.name}/${weighting}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      theory_size: 5,13,32,80,202,510,1286,3243,8192
      weighting: lob,uniform
      seed: 0,1,2
# joblib's default n_jobs=-1 uses every core; other launchers take their own settings
# (hydra.launcher.ray.init.address=auto for a Ray cluster; partition etc. for submitit_slurm).
