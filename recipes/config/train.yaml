# EBNN Q-learning with experience replay on the navigation task (the project's main job).
#   python recipes/train.py                                   # EBNN, local quadratic Q, best theory
#   python recipes/train.py weighting=none                    # the purely inductive learner
#   python recipes/train.py learner=mlp theory_size=5         # neural Q (Tangent Prop), weakest theory
#   python recipes/train.py run_dir=outputs/train/X resume=true   # continue from the last checkpoint
#   python recipes/train.py refinement=online                 # the theory refined online (lifelong EBNN)
defaults:
  - task: navigation
  - theory: default
  - explain: default
  - learner: local_quadratic
  - exploration: egreedy
  - replay: default
  - evaluation: default
  - logging: default
  - planner: none           # none | dyna | lookahead: model-based baselines on the same theory
  - refinement: none        # none | online: the theory refined from the control episodes (lifelong EBNN)
  - _self_
seed: 0
threads: 1                  # torch's CPU threads; null: torch's own (tests/benchmarks/bench_threads.py)
episodes: 60                # training episodes
weighting: lob              # lob | uniform | none (none: purely inductive, identical otherwise)
theory_size: 8192           # examples per action of the domain theory (one of theory.sizes)
gamma: 0.8                  # the paper's γ and λ
lmbda: 0.7
checkpoint_every: 5         # episodes
resume: false
run_dir: ${hydra:runtime.output_dir}   # a single run: outputs/train/<time>; a sweep job: its subdir
progress: true
hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
