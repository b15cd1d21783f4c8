# The paper's instance-based Q: local quadratic fits over the l = 3 nearest instances.
name: local_quadratic
neighbours: 3
# The inductive component, configured once for EBNN and the inductive learner alike (EBNN adds only
# what is about slopes): the values-only neighbourhood as slopes lose trust, and the curvature ridge.
# 20 and 0.1 won the tuning protocol's step 1 on the inductive learner (sweep/tune_inductive.yaml:
# validation starts, seeds 100-102, 6 settings; recipes/results/summary.md lists them all).
inductive_neighbours: 20
ridge: 0.1
epsilon: 0.01
bounded: true               # untrusted fits stay within their neighbours' values (an averager; see LocalQuadraticQ)
feature_scale: [0.3, 1.0, 0.3, 1.0]   # (d_goal, θ_goal, d_obstacle, θ_obstacle)
cache_size: 8192            # queries whose solved fits are kept for replay and evaluation (the same values; 0: none)
curvature_coef: 0.0         # off: the quadratic term's fit to curvature targets (learner=local_quadratic_curvature turns it on)
