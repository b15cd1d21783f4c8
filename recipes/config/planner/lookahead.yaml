# Model-based lookahead: act (and evaluate) greedily on a depth-`depth` search through the theory,
# predicted rewards along the way and the learned Q at the leaves; replay is unchanged. depth 0 is
# the plain greedy policy.
name: lookahead
depth: 2
terminal_reward: 0.5
