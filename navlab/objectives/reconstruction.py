"""BEV reconstruction objectives: BCE (eq. 2.1), ELBO (eq. 2.2), contrastive + BCE (eq. 2.4)."""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from navlab.objectives._validation import require_same_shape
from navlab.objectives.infonce import info_nce_loss

Reduction = Literal["mean", "sample_sum"]

# exp(logvar) underflows to 0 (KL -> inf) below about -88 and overflows above +88 in
# float32; these bounds keep the KL finite and are far outside any useful variance.
_LOGVAR_MIN, _LOGVAR_MAX = -30.0, 30.0


def bce_reconstruction_loss(
    logits: torch.Tensor,  # (B, C, H, W)
    target: torch.Tensor,  # (B, C, H, W)
    *,
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Binary cross-entropy of a BEV prediction, eq. 2.1, from logits.

    Computed with ``F.binary_cross_entropy_with_logits`` so saturated logits stay finite.

    Args:
        logits: Predicted BEV logits, shape (B, C, H, W) (any shape with batch first works).
        target: Ground-truth BEV in [0, 1] (bool/uint8 are cast), same shape as ``logits``.
        reduction: ``"mean"`` averages over all elements; ``"sample_sum"`` sums over all
            non-batch elements and averages over the batch (the ELBO's scale).

    Returns:
        Scalar loss.

    Raises:
        ValueError: On mismatched shapes, a 0-d input or an unknown reduction.
    """
    fn = "bce_reconstruction_loss"
    require_same_shape(fn, logits=logits, target=target)
    if logits.ndim == 0:
        raise ValueError(f"{fn}: logits must have a batch dimension, got a scalar")
    per_element = F.binary_cross_entropy_with_logits(
        logits, target.to(logits.dtype), reduction="none"
    )
    if reduction == "mean":
        return per_element.mean()
    if reduction == "sample_sum":
        return per_element.flatten(start_dim=1).sum(dim=1).mean()
    raise ValueError(f"{fn}: reduction must be 'mean' or 'sample_sum', got {reduction!r}")


def elbo_loss(
    logits: torch.Tensor,  # (B, C, H, W)
    target: torch.Tensor,  # (B, C, H, W)
    mu: torch.Tensor,  # (B, Z)
    logvar: torch.Tensor,  # (B, Z)
    *,
    beta: float = 1.0,
) -> torch.Tensor:
    """Negative ELBO of a VAE with a Bernoulli decoder, eq. 2.2.

    ``L = mean_b [ sum_pixels BCE(logits_b, target_b) + beta * KL(N(mu_b, exp(logvar_b)) ||
    N(0, I)) ]`` with ``KL = -1/2 sum_z (1 + logvar - mu^2 - exp(logvar))``. Both terms are
    summed per sample (over pixels and over latents) and then averaged over the batch, so
    beta = 1 is the true negative ELBO. ``logvar`` is clamped to [-30, 30] to keep the KL
    finite at (near-)zero or huge variance.

    Args:
        logits: Predicted BEV logits, shape (B, C, H, W).
        target: Ground-truth BEV in [0, 1], same shape as ``logits``.
        mu: Posterior means, shape (B, Z).
        logvar: Posterior log-variances, same shape as ``mu``.
        beta: Weight of the KL term (beta-VAE); must be >= 0.

    Returns:
        Scalar loss.

    Raises:
        ValueError: On mismatched shapes, batch sizes or a negative beta.
    """
    fn = "elbo_loss"
    reconstruction = bce_reconstruction_loss(logits, target, reduction="sample_sum")
    require_same_shape(fn, mu=mu, logvar=logvar)
    if mu.ndim < 2 or mu.shape[0] != logits.shape[0]:
        raise ValueError(
            f"{fn}: mu must have shape (B, Z) with B = {logits.shape[0]} as in logits, "
            f"got {tuple(mu.shape)}"
        )
    if beta < 0:
        raise ValueError(f"{fn}: beta must be >= 0, got {beta}")
    logvar = logvar.clamp(_LOGVAR_MIN, _LOGVAR_MAX)
    kl = -0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp()).flatten(start_dim=1).sum(dim=1)
    return reconstruction + beta * kl.mean()


def contrastive_reconstruction_loss(
    logits: torch.Tensor,  # (B, C, H, W)
    target: torch.Tensor,  # (B, C, H, W)
    anchor: torch.Tensor,  # (B, D)
    positive: torch.Tensor,  # (B, D)
    negatives: torch.Tensor | None = None,  # (B, K, D), (K, D) or None
    *,
    beta: float = 1.0,
    temperature: float = 0.1,
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Contrastive-with-reconstruction loss, eq. 2.4: ``L_CR = L_R + beta * L_InfoNCE``.

    Args:
        logits: Predicted BEV logits, shape (B, C, H, W).
        target: Ground-truth BEV in [0, 1], same shape as ``logits``.
        anchor: Anchor embeddings, shape (B', D).
        positive: Positive embeddings, shape (B', D).
        negatives: As in :func:`info_nce_loss`.
        beta: Weight of the InfoNCE term; must be >= 0.
        temperature: InfoNCE temperature, > 0.
        reduction: Reduction of L_R, as in :func:`bce_reconstruction_loss`.

    Returns:
        Scalar loss.

    Raises:
        ValueError: On any error of the two parts or a negative beta.
    """
    if beta < 0:
        raise ValueError(f"contrastive_reconstruction_loss: beta must be >= 0, got {beta}")
    reconstruction = bce_reconstruction_loss(logits, target, reduction=reduction)
    contrastive = info_nce_loss(anchor, positive, negatives, temperature=temperature)
    return reconstruction + beta * contrastive
