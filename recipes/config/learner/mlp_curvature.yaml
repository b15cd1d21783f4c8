# The neural Q with a curvature loss (the paper's open question d): Hessian-vector products of Q
# along random directions fitted to the explained λ-return's Hessian, weighted by C_t² (LOB*'s
# trust, squared). Everything else is mlp's. curvature_coef is kept by sweep/tune_mlp_curvature.yaml,
# which writes it here.
defaults:
  - mlp
  - _self_
curvature_coef: 0.01
