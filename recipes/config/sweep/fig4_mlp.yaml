# @package _global_
# The neural path (the paper's footnote 3): Tangent Prop, the weakest and the best theory x
# {lob, uniform} x 10 seeds; middle theories in sweep/fig4_mlp_middle.yaml, the neural inductive
# learner in sweep/fig4_mlp_inductive.yaml.
defaults:
  - fig4
  - override /learner: mlp
# 150 episodes: the neural learners settle later than the local quadratic ones (tuning runs).
episodes: 150
