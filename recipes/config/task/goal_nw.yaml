# Transfer variant: the goal in the north-west corner (the original's mirror image).
goal: [-0.55, 0.55]
