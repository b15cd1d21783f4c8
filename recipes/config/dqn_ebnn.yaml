# TorchRL's DQN example (pytorch/rl sota-implementations/dqn/dqn_cartpole.py + config_cartpole.yaml)
# on the navigation task, with EBNN swapped in (recipes/dqn_ebnn.py). Sizes scaled to the task:
# 50-step episodes, a few thousand frames instead of 500,000.
#   python recipes/dqn_ebnn.py                        # EBNN: EBNNLoss + the explainer and LOB* on buffer writes
#   python recipes/dqn_ebnn.py ebnn.enabled=false     # TorchRL's own DQN (DQNLoss), the same loop
#   python recipes/dqn_ebnn.py buffer.sampler=slice   # [slices, T] samples: TD(λ) along each slice
#   python recipes/dqn_ebnn.py compile.compile=true   # the update under torch.compile
defaults:
  - task: navigation
  - theory: default
  - explain: default
  - _self_
device: null
seed: 0
threads: 1                    # torch's CPU threads; null: torch's own (tests/benchmarks/bench_threads.py)

# collector
collector:
  total_frames: 3000
  frames_per_batch: 100
  eps_start: 1.0
  eps_end: 0.05
  annealing_frames: 1500
  init_random_frames: 200
  num_envs: 1                 # > 1: a SerialEnv of that many; the loop flattens its [envs, T] batches

# buffer
buffer:
  buffer_size: 10_000
  batch_size: 128
  sampler: random             # random (TorchRL's default; TD(0) targets) | slice (TD(λ) along [16, 8] slices)
  slice_len: 8
  prioritized: false          # TorchRL's prioritized buffer (needs its compiled extension: see README)

# logger
logger:
  backend: csv                # TorchRL's loggers: csv | tensorboard | wandb | null
  exp_name: dqn_ebnn
  test_interval: 1000         # frames
  num_test_episodes: 20       # test starts, greedy policy: the success rate is logged

# Optim
optim:
  lr: 1.0e-3

# loss
loss:
  gamma: 0.8                  # the paper's γ and λ
  lmbda: 0.7                  # with buffer.sampler=slice
  hard_update_freq: 50
  num_updates: 10

# EBNN: what the swap adds
ebnn:
  enabled: true
  theory_size: 8192           # examples per action of the domain theory (trained first if missing)
  weighting: lob              # lob | uniform | none (none: DQN's own targets with EBNN's loss, no theory)
  slope_coef: 0.1            # the neural Q's tuned value (learner/mlp.yaml: the same Q network, the same task)

compile:
  compile: false
  compile_mode:               # torch.compile's mode (default: its default)

hydra:
  run:
    dir: outputs/dqn_ebnn/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
