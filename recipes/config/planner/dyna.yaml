# Dyna (Sutton 1990) on the domain theory: after each real episode, `rollouts` imagined episodes of
# at most `horizon` steps through the theory, from visited states, ε-greedy on the current Q, stored
# beside the real ones and replayed with the same TD(λ) targets. With weighting=none this is Dyna;
# with lob or uniform, EBNN also explains the imagined steps (the theory predicts its own steps
# exactly, so their slopes are fully trusted). rollouts and horizon are the values sweep/tune_dyna.yaml
# kept (every setting tried: recipes/results/model_based.md); the tuning writes them here.
name: dyna
rollouts: 8
horizon: 8
terminal_reward: 0.5        # |predicted reward| that ends an imagined episode (rewards are ±1 at the end only)
