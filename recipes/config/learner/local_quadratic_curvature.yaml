# The paper's local quadratic Q with curvature targets (the paper's open question d): each of the
# l nearest instances also carries the explained λ-return's Hessian, and the fit's quadratic term
# is pulled to it with weight curvature_coef · C_t² (LOB*'s trust, squared). Everything else is
# local_quadratic's. curvature_coef is kept by sweep/tune_curvature.yaml, which writes it here.
defaults:
  - local_quadratic
  - _self_
curvature_coef: 0.01
