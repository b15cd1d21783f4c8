# TorchRL's TD3 example (pytorch/rl sota-implementations/td3/td3.py + config.yaml) on a
# real-valued-action task, with EBNN swapped in (recipes/td3_ebnn.py). Sizes scaled to two CPU
# cores: tens of thousands of frames instead of a million. A reported condition is a task and a
# method, each a config group whose files hold what the study ran and its tuning kept:
#   python recipes/td3_ebnn.py                               # EBNN-TD3, the strong theory, continuous navigation
#   python recipes/td3_ebnn.py method=td3                    # TorchRL's own TD3 (TD3Loss), the same loop
#   python recipes/td3_ebnn.py task=point_mass method=ebnn   # dm_control's point_mass, easy (the study's)
#   python recipes/td3_ebnn.py method=ebnn_weak              # the weakest theory (64 transitions)
#   python recipes/td3_ebnn.py method=ebnn_state_slopes      # the ablation: state slopes only
#   python recipes/td3_ebnn.py method=dyna                   # Dyna-TD3; method=mage: MAGE-TD3
defaults:
  - _self_                    # first: the task and the method below override these generic values
  - task: navigation          # navigation | point_mass
  - method: ebnn              # td3 | ebnn | ebnn_weak | ebnn_state_slopes | dyna | mage
seed: 0
threads: 1                    # torch's CPU threads; null: torch's own (tests/benchmarks/bench_threads.py)
progress: true                # tqdm's bar over the frames
env:                          # the task's (task/*.yaml): its name and frame_skip
  max_episode_steps: null     # null: the task's own (navigation 50, point_mass 1000 / frame_skip)

collector:                    # total_frames: the task's budget (task/*.yaml)
  init_random_frames: 1_000
  frames_per_batch: 250

replay_buffer:
  size: 100_000

optim:
  utd_ratio: 1.0
  gamma: 0.99
  lr: 3.0e-4                  # TorchRL's TD3 default; each task's file holds its tuned value
  weight_decay: 0.0
  batch_size: 256
  target_update_polyak: 0.995
  policy_update_delay: 2
  policy_noise: 0.2
  noise_clip: 0.5

network:
  hidden_sizes: [64, 64]
  activation: tanh            # the same networks for TD3 and EBNN-TD3 (Tangent Prop wants smooth critics)

exploration:
  sigma: 0.1

logger:
  backend: csv                # TorchRL's loggers: csv | tensorboard | wandb | null
  exp_name: td3_ebnn
  eval_iter: 2_500            # frames between evaluations (the task's file: its study's)
  eval_episodes: 10           # navigation: the first test starts (success rate); point_mass: returns
  eval_starts: test           # navigation: test (reporting) | validation (tuning; disjoint starts)

checkpoint:                   # point_mass: a killed run resumes exactly (its episodes end at batch ends)
  every: 0                    # frames between checkpoints (the run folder's checkpoint.pt); 0: none
  resume: false               # continue from the run folder's checkpoint.pt where there is one

# EBNN: what the swap adds
ebnn:
  enabled: true               # the method's (method/*.yaml)
  theory_size: 16384          # transitions the domain theory M(s, a) is trained on (trained first if missing)
  theory_hidden: [64, 64]
  theory_steps: 4000
  theory_prior: 1.0
  theory_dir: ${oc.env:EBNN_CACHE,${oc.env:HOME}/.cache/ebnn_rl}/continuous_theories
  weighting: lob              # lob | uniform | none
  max_prediction_error: 1.0   # LOB*'s e_max (E2), in the raw units of the observation and reward
  slope_coef: 0.1             # tuned per task (task/*.yaml)
  action_slope_coef: null     # null: slope_coef; 0: state slopes only (the ablation)

# Baselines on the same theory (ebnn.theory_*): method=dyna | mage
dyna:                         # Dyna-TD3: imagined transitions through the theory, mixed into every batch
  enabled: false
  rollouts: 250               # imagined episodes started per collected batch, from sampled visited states
  horizon: 5
  terminal_reward: null       # |r̂| that ends an imagined episode; null: the task's (navigation 0.5: its ±1
                              # endings; point_mass none: its shaped reward ends nothing)
  real_fraction: 0.5          # of each batch; the rest imagined (tuned per task: task/*.yaml)
mage:                         # MAGE (D'Oro & Jaśkowski 2020): the TD error's action gradient through the theory
  enabled: false
  gradient_coef: 1.0
  td_coef: 0.05               # tuned per task (task/*.yaml)

hydra:
  run:
    dir: outputs/td3_ebnn/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
