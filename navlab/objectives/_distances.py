"""Distances and similarities between embeddings, safe at zero distance and zero vectors."""

from __future__ import annotations

import torch

# Norms at or below this are treated as zero vectors when normalising.
_ZERO_NORM = 1e-12


def unit_vectors(x: torch.Tensor) -> torch.Tensor:
    """L2-normalise along the last dimension, leaving (near-)zero vectors unscaled.

    Dividing a zero vector by a clamped norm (``F.normalize``) yields gradients of size
    1/eps; dividing by 1 instead keeps the gradient bounded and makes the cosine
    similarity with a zero vector exactly 0.

    Args:
        x: Embeddings, shape (..., D).

    Returns:
        Tensor of shape (..., D) with unit rows, or the original row where its norm is ~0.
    """
    norm = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    return x / torch.where(norm > _ZERO_NORM, norm, torch.ones_like(norm))


def cosine_similarity(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise cosine similarity (0 where either row is a zero vector).

    Args:
        a: Embeddings, shape (..., D).
        b: Embeddings broadcastable against ``a``, shape (..., D).

    Returns:
        Tensor of shape (...).
    """
    return (unit_vectors(a) * unit_vectors(b)).sum(dim=-1)


def pairwise_euclidean(x: torch.Tensor) -> torch.Tensor:
    """All-pairs Euclidean distances of the rows of ``x``.

    The difference-based kernel (no Gram-matrix shortcut) gives exactly 0 for identical
    rows, and cdist's backward returns a zero (sub)gradient at zero distance.

    Args:
        x: Embeddings, shape (N, D).

    Returns:
        Tensor of shape (N, N).
    """
    return torch.cdist(x, x, compute_mode="donot_use_mm_for_euclid_dist")
