# Transfer variant: obstacle and goal both moved (obstacle north-east of centre, goal south-west).
obstacle: [0.3, 0.25]
goal: [-0.5, -0.45]
