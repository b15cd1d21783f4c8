# Model-based lookahead: act (and evaluate) greedily on a depth-`depth` search through the theory,
# predicted rewards along the way and the learned Q at the leaves; replay is unchanged. depth 0 is
# the plain greedy policy. depth and terminal_reward are the values sweep/tune_lookahead.yaml kept
# (every setting tried: recipes/results/model_based.md); the tuning writes them here.
name: lookahead
depth: 2
terminal_reward: 0.75       # |predicted reward| treated as the episode's end along a searched path
