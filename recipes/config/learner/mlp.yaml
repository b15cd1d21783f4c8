# A neural Q trained with EBNNLoss (Tangent Prop), the paper's footnote 3.
name: mlp
hidden: 64
lr: 0.003                   # the tuning protocol's pick (sweep/tune_mlp_inductive.yaml: 3e-4, 1e-3, 3e-3)
slope_coef: 0.1            # kept by sweep/tune_mlp_ebnn.yaml (0.1, 1, 10), which writes it here
updates_per_sweep: 20       # gradient steps per replay sweep
slices: 16                  # [slices, T] batches from SliceSampler
slice_len: 8
tau: 0.05                   # SoftUpdate of the target network
act_with: online            # online | target: the policy (acting, evaluation) reads the online or the target network
curvature_coef: 0.0         # off: the curvature loss's weight (learner=mlp_curvature turns it on)
