# Roll random episodes on the navigation task and print their outcomes.
episodes: 20
seed: 0
task: {}          # keyword arguments of envs.navigation.reach (step_size, goal, ...)
hydra:
  run:
    dir: outputs/random_episodes/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
