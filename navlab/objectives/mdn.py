"""Negative log-likelihood of a mixture density network (thesis eq. 2.6, MDN-RNN memory)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from navlab.objectives._validation import require_same_shape

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def mdn_nll(
    pi_logits: torch.Tensor,  # (B, K) or (B, T, K)
    mu: torch.Tensor,  # (..., K, D)
    log_sigma: torch.Tensor,  # (..., K, D)
    target: torch.Tensor,  # (..., D)
    *,
    log_sigma_min: float = -7.0,
) -> torch.Tensor:
    """NLL of ``target`` under a mixture of K diagonal Gaussians, eq. 2.6.

    ``-mean log sum_k pi_k prod_d N(target_d; mu_kd, sigma_kd)`` with ``pi = softmax(pi_logits)``,
    evaluated as ``-logsumexp_k(log_softmax(pi_logits)_k + sum_d log N(...))``. The mean runs
    over every leading position (batch, and time if present). ``log_sigma`` is clamped from
    below so that a collapsed variance gives a large but finite loss.

    Args:
        pi_logits: Unnormalised mixture weights, shape (B, K) or (B, T, K).
        mu: Component means, shape pi_logits.shape + (D,).
        log_sigma: Component log standard deviations, same shape as ``mu``.
        target: Observed values, shape pi_logits.shape[:-1] + (D,).
        log_sigma_min: Lower clamp of ``log_sigma`` (-7 means sigma >= 9e-4).

    Returns:
        Scalar loss.

    Raises:
        ValueError: When the shapes do not follow the layout above.
    """
    fn = "mdn_nll"
    require_same_shape(fn, mu=mu, log_sigma=log_sigma)
    if pi_logits.ndim not in (2, 3):
        raise ValueError(
            f"{fn}: pi_logits must have shape (B, K) or (B, T, K), got {tuple(pi_logits.shape)}"
        )
    if mu.shape[:-1] != pi_logits.shape:
        raise ValueError(
            f"{fn}: mu must have shape {tuple(pi_logits.shape)} + (D,) to match pi_logits, "
            f"got {tuple(mu.shape)}"
        )
    if target.shape != pi_logits.shape[:-1] + mu.shape[-1:]:
        raise ValueError(
            f"{fn}: target must have shape {tuple(pi_logits.shape[:-1] + mu.shape[-1:])}, "
            f"got {tuple(target.shape)}"
        )
    log_sigma = log_sigma.clamp_min(log_sigma_min)
    z = (target.unsqueeze(-2) - mu) * torch.exp(-log_sigma)
    log_component = (-0.5 * z.pow(2) - log_sigma - _LOG_SQRT_2PI).sum(dim=-1)
    log_mixture = torch.logsumexp(F.log_softmax(pi_logits, dim=-1) + log_component, dim=-1)
    return -log_mixture.mean()
