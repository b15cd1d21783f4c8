# The paper's instance-based Q: local quadratic fits over the l = 3 nearest instances.
name: local_quadratic
neighbours: 3
inductive_neighbours: 9     # values-only neighbourhood as slopes lose trust (the inductive fallback)
ridge: 0.01
epsilon: 0.01
bounded: true               # untrusted fits stay within their neighbours' values (an averager; see LocalQuadraticQ)
feature_scale: [0.3, 1.0, 0.3, 1.0]   # (d_goal, θ_goal, d_obstacle, θ_obstacle)
