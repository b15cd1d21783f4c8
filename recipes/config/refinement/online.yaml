# Lifelong EBNN (ebnn_rl.refinement.TheoryRefinement): after every training episode the theory is
# refitted, warm-started under its own MAP prior, on its training data plus every real transition
# so far, and the stored episodes are re-explained before replay. Its held-out error goes to
# metrics.csv at every evaluation.
name: online
steps: 100                  # Adam steps per refit (cosine schedule)
batch_size: 256             # transitions per action per step
lr: 0.003
