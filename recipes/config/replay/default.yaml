# Experience replay (Lin 1991): every episode is kept; after each new one, `sweeps` times, all
# value and slope targets are recomputed under the current Q and the learner is refitted.
sweeps: 1
capacity: 100000
