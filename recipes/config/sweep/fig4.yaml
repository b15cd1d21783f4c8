# @package _global_
# The paper's Fig. 4, local quadratic Q: the weakest and the best theory x {lob, uniform} x 10
# seeds here; the seven middle theories (LOB*, 5 seeds) in sweep/fig4_middle.yaml; the inductive
# learner (10 seeds) in sweep/fig4_inductive.yaml; the neural Q in sweep/fig4_mlp*.yaml. One
# sweep directory for all of them: python recipes/studies/fig4/report.py aggregates it.
#   python recipes/train.py -m +sweep=fig4                        # local processes (joblib)
#   python recipes/train.py -m +sweep=fig4 hydra/launcher=ray_cluster hydra.sweep.dir=<shared folder>/fig4  # a Ray cluster
#   python recipes/train.py -m +sweep=fig4 hydra/launcher=submitit_slurm   # SLURM (hydra-submitit-launcher)
# Reporting seeds 0-9; tuning used 100-102 and the validation starts (sweep/tune_*.yaml).
defaults:
  - override /hydra/launcher: joblib
# 120 episodes: on the tuning runs the inductive local quadratic learner, the slowest, is flat
# from about episode 60; the budget doubles that.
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
      theory_size: 5,8192
      weighting: lob,uniform
      seed: range(10)
# joblib's default n_jobs=-1 uses every core (one thread each); other launchers take their own
# settings (RAY_ADDRESS for ray_cluster: config/hydra/launcher/ray_cluster.yaml; partition etc. for
# submitit_slurm). docs/study.md says how to run the whole study on a cluster.
