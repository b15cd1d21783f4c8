# A neural Q trained with EBNNLoss (Tangent Prop), the paper's footnote 3.
name: mlp
hidden: 64
lr: 0.001
slope_coef: 1.0
updates_per_sweep: 20       # gradient steps per replay sweep
slices: 16                  # [slices, T] batches from SliceSampler
slice_len: 8
tau: 0.05                   # SoftUpdate of the target network
