"""Every tensordict key EBNN reads or writes, declared once (DESIGN section 3).

Modules take these as defaults and rename them with ``set_keys``, as in TorchRL.
"""

from __future__ import annotations

EBNN = "ebnn"

OBSERVATION = "observation"
ACTION = "action"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
ACTION_VALUE = "action_value"  # [*B, A], as QValueModule writes it
TRAJ_IDS = ("collector", "traj_ids")  # [*B, T]: the trajectory each step belongs to, as collectors write it
COLLECTOR_MASK = ("collector", "mask")  # [*B, T]: valid (not padded) steps, as TorchRL's collectors write it
ACTION_VALUE_GRAD = "action_value_grad"  # [*B, A, d]: ∂Q(s, a)/∂s, where a Q approximator gives it
ACTION_VALUE_HESSIAN = "action_value_hessian"  # [*B, A, d, d]: ∂²Q(s, a)/∂s², where a Q approximator gives it

PREDICTED_OBSERVATION = (EBNN, "predicted_observation")  # [*B, T, d]  M_{a_t}(s_t)
PREDICTED_REWARD = (EBNN, "predicted_reward")  # [*B, T, 1]  r̂_{a_t}(s_t)
MODEL_JACOBIAN = (EBNN, "model_jacobian")  # [*B, T, d, d]  J_t[i, j] = ∂s'_i/∂s_j
REWARD_GRADIENT = (EBNN, "reward_gradient")  # [*B, T, d]  ρ_t = ∂r̂/∂s
MODEL_ACTION_JACOBIAN = (EBNN, "model_action_jacobian")  # [*B, T, d, m]  Jᵃ_t = ∂s'/∂a (real-valued actions)
REWARD_ACTION_GRADIENT = (EBNN, "reward_action_gradient")  # [*B, T, m]  ρᵃ_t = ∂r̂/∂a (real-valued actions)
MODEL_HESSIAN = (EBNN, "model_hessian")  # [*B, T, d, d, d]  ∇²M_t[k, i, j] = ∂²s'_k/∂s_i∂s_j (curvature)
REWARD_HESSIAN = (EBNN, "reward_hessian")  # [*B, T, d, d]  ∇²r̂_t (curvature)
ACCURACY = (EBNN, "accuracy")  # [*B, T, 1]  c_t (E2)
SLOPE_WEIGHT = (EBNN, "slope_weight")  # [*B, T, 1]  C_t (E3)
CURVATURE_WEIGHT = (EBNN, "curvature_weight")  # [*B, T, 1]  C_t^p, the curvature targets' trust
VALUE_TARGET = (EBNN, "value_target")  # [*B, T, 1]  Q̂_t (E4)
SLOPE_TARGET = (EBNN, "slope_target")  # [*B, T, d]  ∇̂_t (E5)
CURVATURE_TARGET = (EBNN, "curvature_target")  # [*B, T, d, d]  Ĥ_t (E5 differentiated)

EXPLANATION = (PREDICTED_OBSERVATION, PREDICTED_REWARD, MODEL_JACOBIAN, REWARD_GRADIENT, ACCURACY)
