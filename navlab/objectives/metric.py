"""Distance-based metric-learning losses: triplet (thesis eq. 3.1), contrastive, SNN."""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from navlab.objectives._distances import cosine_similarity, pairwise_euclidean, unit_vectors
from navlab.objectives._validation import require_ndim, require_positive, require_same_shape

TripletDistance = Literal["euclidean", "cosine"]


def _check_labelled_batch(fn: str, embeddings: torch.Tensor, labels: torch.Tensor) -> None:
    require_ndim(fn, "embeddings", embeddings, 2, "(N, D)")
    require_ndim(fn, "labels", labels, 1, "(N,)")
    if labels.shape[0] != embeddings.shape[0]:
        raise ValueError(
            f"{fn}: labels has {labels.shape[0]} entries but embeddings has "
            f"{embeddings.shape[0]} rows"
        )
    if embeddings.shape[0] < 2:
        raise ValueError(f"{fn}: embeddings needs at least 2 rows to form pairs")


def triplet_loss(
    anchor: torch.Tensor,  # (B, D)
    positive: torch.Tensor,  # (B, D)
    negative: torch.Tensor,  # (B, D)
    *,
    margin: float = 1.0,
    distance: TripletDistance = "euclidean",
) -> torch.Tensor:
    """Triplet margin loss, thesis eq. 3.1, averaged over the batch.

    ``mean_b max(d(a_b, p_b) - d(a_b, n_b) + margin, 0)``. With ``distance="euclidean"``,
    d is the *squared* L2 distance, as eq. 3.1 writes it (unlike ``nn.TripletMarginLoss``,
    which uses the plain distance). With ``distance="cosine"``, d = 1 - cos(a, b), and a zero
    vector has cosine 0 to everything. The thesis sums over the batch; the mean keeps the
    scale independent of the batch size.

    Args:
        anchor: Anchor embeddings, shape (B, D).
        positive: Positive embeddings, shape (B, D).
        negative: Negative embeddings, shape (B, D).
        margin: The epsilon of eq. 3.1; must be >= 0.
        distance: ``"euclidean"`` (squared L2) or ``"cosine"`` (1 - cosine similarity).

    Returns:
        Scalar loss.

    Raises:
        ValueError: On mismatched or non-2-D shapes, a negative margin or an unknown distance.
    """
    fn = "triplet_loss"
    require_ndim(fn, "anchor", anchor, 2, "(B, D)")
    require_same_shape(fn, anchor=anchor, positive=positive, negative=negative)
    if margin < 0:
        raise ValueError(f"{fn}: margin must be >= 0, got {margin}")
    if distance == "euclidean":
        d_pos = (anchor - positive).pow(2).sum(dim=-1)
        d_neg = (anchor - negative).pow(2).sum(dim=-1)
    elif distance == "cosine":
        d_pos = 1.0 - cosine_similarity(anchor, positive)
        d_neg = 1.0 - cosine_similarity(anchor, negative)
    else:
        raise ValueError(f"{fn}: distance must be 'euclidean' or 'cosine', got {distance!r}")
    return F.relu(d_pos - d_neg + margin).mean()


def _mean_of_nonzero(losses: torch.Tensor) -> torch.Tensor:
    # pytorch-metric-learning's AvgNonZeroReducer: pairs already satisfied do not dilute
    # the average; with none left the part is an exact zero that still joins the graph.
    active = (losses > 0).sum()
    return losses.sum() / active.clamp_min(1)


def contrastive_loss(
    embeddings: torch.Tensor,  # (N, D)
    labels: torch.Tensor,  # (N,)
    *,
    pos_margin: float = 0.0,
    neg_margin: float = 1.0,
    normalize_embeddings: bool = False,
) -> torch.Tensor:
    """Pairwise contrastive loss with the VEP upstream defaults (pos margin 0, neg margin 1).

    Over all unordered pairs i < j, with d_ij the (non-squared) Euclidean distance:
    positive pairs (``labels[i] == labels[j]``) cost ``relu(d_ij - pos_margin)`` and negative
    pairs cost ``relu(neg_margin - d_ij)``. Each part is averaged over its pairs whose cost is
    > 0 (a part with no such pair contributes 0), and the two parts are summed. This equals
    pytorch-metric-learning's ``ContrastiveLoss`` with its ``AvgNonZeroReducer``: that library
    counts every pair twice (i, j) and (j, i), which leaves a non-zero average unchanged.
    The gradient at d_ij = 0 is the zero subgradient, so identical embeddings stay finite.

    Args:
        embeddings: Embeddings, shape (N, D), N >= 2.
        labels: Group labels, shape (N,); anchors and positives of one group share a label.
        pos_margin: Distance below which a positive pair costs nothing.
        neg_margin: Distance beyond which a negative pair costs nothing.
        normalize_embeddings: L2-normalise rows before measuring distances.
            pytorch-metric-learning's ``LpDistance`` does this by default, so ``True``
            reproduces the upstream VEP code exactly; ``False`` follows the formula above.

    Returns:
        Scalar loss.

    Raises:
        ValueError: On bad shapes, fewer than 2 rows, or ``neg_margin < pos_margin``.
    """
    fn = "contrastive_loss"
    _check_labelled_batch(fn, embeddings, labels)
    if neg_margin < pos_margin:
        raise ValueError(f"{fn}: neg_margin ({neg_margin}) must be >= pos_margin ({pos_margin})")
    if normalize_embeddings:
        embeddings = unit_vectors(embeddings)
    i, j = torch.triu_indices(len(labels), len(labels), offset=1, device=embeddings.device)
    dist = pairwise_euclidean(embeddings)[i, j]
    same = labels[i] == labels[j]
    pos_part = _mean_of_nonzero(F.relu(dist[same] - pos_margin))
    neg_part = _mean_of_nonzero(F.relu(neg_margin - dist[~same]))
    return pos_part + neg_part


def soft_nearest_neighbor_loss(
    embeddings: torch.Tensor,  # (N, D)
    labels: torch.Tensor,  # (N,)
    *,
    temperature: float = 1.0,
) -> torch.Tensor:
    """Soft nearest neighbour loss (Frosst et al., 2019).

    ``-mean_i log( sum_{j != i, y_j = y_i} exp(-d_ij / T) / sum_{k != i} exp(-d_ik / T) )``
    with d the squared Euclidean distance, computed with log-sum-exp (no epsilon needed).
    Rows whose label occurs nowhere else in the batch have an empty numerator; they are
    left out of the mean rather than contributing an infinite loss.

    Args:
        embeddings: Embeddings, shape (N, D), N >= 2.
        labels: Class labels, shape (N,).
        temperature: T > 0; larger values weigh far neighbours more.

    Returns:
        Scalar loss, >= 0.

    Raises:
        ValueError: On bad shapes, T <= 0, or when no row has a same-label partner.
    """
    fn = "soft_nearest_neighbor_loss"
    _check_labelled_batch(fn, embeddings, labels)
    require_positive(fn, "temperature", temperature)
    n = len(labels)
    others = ~torch.eye(n, dtype=torch.bool, device=labels.device)
    partners = (labels[:, None] == labels[None, :]) & others
    has_partner = partners.any(dim=1)
    if not bool(has_partner.any()):
        raise ValueError(f"{fn}: no label occurs twice in labels, so every row lacks a partner")
    # Keep only rows with a partner before log-sum-exp: an all -inf numerator row would
    # turn the backward pass into 0 * nan even if the row were dropped afterwards.
    logits = -pairwise_euclidean(embeddings)[has_partner].pow(2) / temperature
    log_num = logits.masked_fill(~partners[has_partner], -torch.inf).logsumexp(dim=1)
    log_den = logits.masked_fill(~others[has_partner], -torch.inf).logsumexp(dim=1)
    return (log_den - log_num).mean()
