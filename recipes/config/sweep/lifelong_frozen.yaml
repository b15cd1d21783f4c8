# @package _global_
# Study A's frozen theories: seeds 5-9 of the 13- and 32-example theories (Fig. 4 ran 0-4).
defaults:
  - lifelong
  - override /refinement: none
hydra:
  sweeper:
    params:
      theory_size: 13,32
      seed: 5,6,7,8,9
