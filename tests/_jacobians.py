"""A check shared by the tests of real-valued-action explanations: against ``torch.func``."""

from __future__ import annotations

import torch


def assert_explains_like_jacrev(explanation, model, s: torch.Tensor, a: torch.Tensor) -> None:
    """``explanation = (ŝ', r̂, Jˢ, ρˢ, Jᵃ, ρᵃ)`` of ``model`` at ``(s [B, d], a [B, m])`` equals
    ``torch.func.jacrev`` of the model, sample by sample."""
    nxt, _, jac_s, rho_s, jac_a, rho_a = explanation
    torch.testing.assert_close(nxt, model(s, a)[0].detach())
    for i in range(len(s)):
        (js, ja), (rs, ra) = (
            torch.func.jacrev(lambda x, y, o=o: model(x, y)[o], argnums=(0, 1))(s[i], a[i]) for o in (0, 1)
        )
        torch.testing.assert_close(jac_s[i], js)
        torch.testing.assert_close(jac_a[i], ja)
        torch.testing.assert_close(rho_s[i], rs[0])
        torch.testing.assert_close(rho_a[i], ra[0])


def assert_second_derivatives_like_autograd(hessian, reward_hessian, model, s: torch.Tensor, a: torch.Tensor) -> None:
    """``hessian [B, d, d, d]`` (``[i, k] = ∇²ŝ'_k``) and ``reward_hessian [B, d, d]`` of a
    discrete-action ``model`` at ``(s [B, d], a [B])`` equal autograd's Hessians, sample by sample."""
    hess = torch.autograd.functional.hessian
    for i in range(len(s)):
        for k in range(s.shape[-1]):
            torch.testing.assert_close(hessian[i, k], hess(lambda x, k=k, a=a[i]: model(x, a)[0][k], s[i]))
        torch.testing.assert_close(reward_hessian[i], hess(lambda x, a=a[i]: model(x, a)[1][0], s[i]))
