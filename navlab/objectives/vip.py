"""Value-Implicit Pre-training objective (Ma et al., 2023; facebookresearch/vip)."""

from __future__ import annotations

import math

import torch

from navlab.objectives._validation import require_ndim, require_same_shape


def vip_loss(
    phi_start: torch.Tensor,  # (B, D)
    phi_t: torch.Tensor,  # (B, D)
    phi_t1: torch.Tensor,  # (B, D)
    phi_goal: torch.Tensor,  # (B, D)
    *,
    gamma: float = 0.98,
    eps: float = 1e-8,
    reward: torch.Tensor | None = None,  # (B,)
) -> torch.Tensor:
    """VIP loss with the value ``V(s; g) = -||phi(s) - phi(g)||_2``.

    ``L = (1 - gamma) * mean(-V(o_0; g)) + log(eps + mean(exp(-(r + gamma * V(o_t+1; g)
    - V(o_t; g)))))``. The log-mean-exp is evaluated as
    ``logaddexp(log eps, logsumexp(x) - log B)``, which is the same quantity without the
    overflow of ``exp``. The reward is ``r = 1[o_t == g] - 1``; VIP samples (o_t, o_t+1)
    strictly before the goal, so it defaults to -1 everywhere.

    Args:
        phi_start: Embeddings of each trajectory's first frame o_0, shape (B, D).
        phi_t: Embeddings of o_t, shape (B, D).
        phi_t1: Embeddings of o_t+1, shape (B, D).
        phi_goal: Embeddings of the goal frame g (the trajectory's last), shape (B, D).
        gamma: Discount in [0, 1] (0.98 in the VIP paper; the thesis code used 0.01).
        eps: Constant inside the log, >= 0 (0 drops it).
        reward: Per-sample reward r, shape (B,); None means -1 for every sample.

    Returns:
        Scalar loss.

    Raises:
        ValueError: On mismatched shapes or out-of-range gamma/eps.
    """
    fn = "vip_loss"
    require_ndim(fn, "phi_start", phi_start, 2, "(B, D)")
    require_same_shape(fn, phi_start=phi_start, phi_t=phi_t, phi_t1=phi_t1, phi_goal=phi_goal)
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"{fn}: gamma must lie in [0, 1], got {gamma}")
    if eps < 0:
        raise ValueError(f"{fn}: eps must be >= 0, got {eps}")
    batch = phi_start.shape[0]
    if reward is None:
        reward = phi_t.new_full((batch,), -1.0)
    elif reward.shape != (batch,):
        raise ValueError(f"{fn}: reward must have shape ({batch},), got {tuple(reward.shape)}")

    def value(phi: torch.Tensor) -> torch.Tensor:
        # vector_norm's backward is the zero subgradient at phi == phi_goal.
        return -torch.linalg.vector_norm(phi - phi_goal, dim=-1)

    start_term = (1.0 - gamma) * (-value(phi_start)).mean()
    x = -(reward + gamma * value(phi_t1) - value(phi_t))
    log_mean_exp = torch.logsumexp(x, dim=0) - math.log(batch)
    log_eps = log_mean_exp.new_tensor(math.log(eps) if eps > 0 else -math.inf)
    return start_term + torch.logaddexp(log_eps, log_mean_exp)
