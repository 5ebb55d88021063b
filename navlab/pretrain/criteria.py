"""Criteria: turn a batch of triplet embeddings into a loss with one of the metric objectives."""

from __future__ import annotations

import torch

from navlab import objectives

LOSSES = ("triplet", "contrastive", "infonce", "snn")


class TripletCriterion:
    """Scores (anchor, positive, negative) embeddings with a selectable metric loss.

    ``triplet`` is thesis eq. 3.1; ``contrastive`` (upstream default), ``infonce`` (eq. 3.2) and
    ``snn`` treat anchor i and positive i as one class and every negative as a class of its own.
    For InfoNCE every negative of the batch serves every anchor.

    Args:
        loss: one of ``triplet``, ``contrastive``, ``infonce``, ``snn``.
        margin: triplet margin (eq. 3.1's epsilon).
        distance: ``euclidean`` or ``cosine`` for the triplet loss.
        temperature: InfoNCE / soft-nearest-neighbour temperature.
        pos_margin: contrastive positive margin.
        neg_margin: contrastive negative margin.
    """

    def __init__(
        self,
        loss: str = "triplet",
        *,
        margin: float = 1.0,
        distance: str = "euclidean",
        temperature: float = 0.1,
        pos_margin: float = 0.0,
        neg_margin: float = 1.0,
    ) -> None:
        if loss not in LOSSES:
            raise ValueError(f"objective.criterion.loss: expected one of {LOSSES}, got {loss!r}")
        self.loss = loss
        self.margin, self.distance, self.temperature = margin, distance, temperature
        self.pos_margin, self.neg_margin = pos_margin, neg_margin

    def __call__(
        self, anchor: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor
    ) -> torch.Tensor:
        """Returns the scalar loss of embeddings of shape (B, D) each."""
        if self.loss == "triplet":
            return objectives.triplet_loss(
                anchor, positive, negative, margin=self.margin, distance=self.distance
            )
        if self.loss == "infonce":
            return objectives.info_nce_loss(
                anchor, positive, negative, temperature=self.temperature
            )
        b = anchor.shape[0]
        ids = torch.arange(b, device=anchor.device)
        embeddings = torch.cat([anchor, positive, negative])
        labels = torch.cat([ids, ids, ids + b])
        if self.loss == "contrastive":
            return objectives.contrastive_loss(
                embeddings, labels, pos_margin=self.pos_margin, neg_margin=self.neg_margin
            )
        return objectives.soft_nearest_neighbor_loss(
            embeddings, labels, temperature=self.temperature
        )
