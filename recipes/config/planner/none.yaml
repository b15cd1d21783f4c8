# No model-based planning: the learner's greedy policy, real episodes only (the paper's setting).
name: none
