# Transfer variant: the goal in the south-west corner, behind the obstacle from the original's start mass.
goal: [-0.55, -0.55]
