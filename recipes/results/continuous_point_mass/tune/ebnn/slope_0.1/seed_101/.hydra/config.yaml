seed: 101
progress: false
env:
  name: point_mass
  max_episode_steps: null
  frame_skip: 8
collector:
  total_frames: 50000
  init_random_frames: 1000
  frames_per_batch: 250
replay_buffer:
  size: 100000
optim:
  utd_ratio: 1.0
  gamma: 0.99
  lr: 0.0003
  weight_decay: 0.0
  batch_size: 256
  target_update_polyak: 0.995
  policy_update_delay: 2
  policy_noise: 0.2
  noise_clip: 0.5
network:
  hidden_sizes:
  - 64
  - 64
  activation: tanh
exploration:
  sigma: 0.1
logger:
  backend: csv
  exp_name: td3_ebnn
  eval_iter: 2500
  eval_episodes: 10
  eval_starts: test
checkpoint:
  every: 2500
  resume: true
ebnn:
  enabled: true
  theory_size: 16384
  theory_hidden:
  - 64
  - 64
  theory_steps: 4000
  theory_prior: 1.0
  theory_dir: ${oc.env:EBNN_CACHE,${oc.env:HOME}/.cache/ebnn_rl}/continuous_theories
  weighting: lob
  max_prediction_error: 1.0
  slope_coef: 0.1
  action_slope_coef: null
dyna:
  enabled: false
  rollouts: 250
  horizon: 5
  terminal_reward: null
  real_fraction: 0.5
mage:
  enabled: false
  gradient_coef: 1.0
  td_coef: 0.05
