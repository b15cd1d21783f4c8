# @package _global_
# The model-based study: lookahead with its tuned depth on all nine theories, 5 seeds (see mb_dyna.yaml).
#   python recipes/train.py -m +sweep=mb_lookahead planner.depth=N planner.terminal_reward=R
defaults:
  - mb_dyna
  - override /planner: lookahead
