# Greedy policy (no exploration, no learning) on the fixed test set of start poses.
eval_every: 5
test_starts: 100
test_seed: 0
split: test                 # test | validation (tuning uses validation starts only)
