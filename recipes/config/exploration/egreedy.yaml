# TorchRL's EGreedyModule over the learner's action values; ε falls linearly from eps_init to
# eps_end over annealing_episodes (one annealing step per episode), then stays there.
eps_init: 0.3
eps_end: 0.02
annealing_episodes: 40
