# Transfer variant: the goal in the south-east corner.
goal: [0.55, -0.55]
