"""InfoNCE with cosine similarity (thesis eqs. 2.3 and 3.2)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from navlab.objectives._distances import unit_vectors
from navlab.objectives._validation import require_ndim, require_positive, require_same_shape


def _negative_similarities(
    fn: str,
    anchor: torch.Tensor,  # (B, D), unit rows
    positive: torch.Tensor,  # (B, D), unit rows
    negatives: torch.Tensor | None,  # (B, K, D), (K, D) or None
) -> torch.Tensor:
    """Cosine similarities of each anchor to its negatives, shape (B, K)."""
    batch, dim = anchor.shape
    if negatives is None:
        if batch < 2:
            raise ValueError(f"{fn}: in-batch negatives need a batch of at least 2 anchors")
        sim = anchor @ positive.T
        # Row i keeps every other row's positive as a negative.
        off_diagonal = ~torch.eye(batch, dtype=torch.bool, device=sim.device)
        return sim[off_diagonal].view(batch, batch - 1)
    if negatives.ndim == 2 and negatives.shape[1] == dim:
        return anchor @ unit_vectors(negatives).T
    if negatives.ndim == 3 and negatives.shape[0] == batch and negatives.shape[2] == dim:
        return torch.einsum("bd,bkd->bk", anchor, unit_vectors(negatives))
    raise ValueError(
        f"{fn}: negatives must have shape ({batch}, K, {dim}) or (K, {dim}) to match anchor, "
        f"got {tuple(negatives.shape)}"
    )


def info_nce_loss(
    anchor: torch.Tensor,  # (B, D)
    positive: torch.Tensor,  # (B, D)
    negatives: torch.Tensor | None = None,  # (B, K, D), (K, D) or None
    *,
    temperature: float = 0.1,
) -> torch.Tensor:
    """InfoNCE: cross-entropy of the positive among {positive, negatives}, batch mean.

    Eqs. 2.3/3.2 with S(a, b) = exp(cos(a, b) / T); as in CPC the denominator sums over
    the positive and all negatives, so per anchor the loss is
    ``-log( exp(s_pos / T) / (exp(s_pos / T) + sum_k exp(s_k / T)) )``, computed as
    ``F.cross_entropy`` on logits whose column 0 is the positive. A zero vector has
    cosine 0 to everything.

    Args:
        anchor: Anchor embeddings, shape (B, D).
        positive: Positive embeddings, shape (B, D); row b is the positive of anchor b.
        negatives: Per-anchor negatives (B, K, D), negatives shared by all anchors (K, D),
            or None to use in-batch negatives: the other rows' positives (needs B >= 2).
        temperature: T > 0.

    Returns:
        Scalar loss.

    Raises:
        ValueError: On mismatched shapes or T <= 0.
    """
    fn = "info_nce_loss"
    require_ndim(fn, "anchor", anchor, 2, "(B, D)")
    require_same_shape(fn, anchor=anchor, positive=positive)
    require_positive(fn, "temperature", temperature)
    anchor, positive = unit_vectors(anchor), unit_vectors(positive)
    pos_sim = (anchor * positive).sum(dim=-1, keepdim=True)
    neg_sim = _negative_similarities(fn, anchor, positive, negatives)
    logits = torch.cat([pos_sim, neg_sim], dim=1) / temperature
    target = torch.zeros(len(logits), dtype=torch.long, device=logits.device)
    return F.cross_entropy(logits, target)
