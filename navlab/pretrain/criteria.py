"""Criteria: score an encoder on a batch with one of the objectives (``criterion(encoder, batch)``).

Each returns a dict of scalars with the training loss under ``"loss"``.
"""

from __future__ import annotations

import torch
from torch import nn

from navlab import objectives
from navlab.encoders import to_float_image

LOSSES = ("triplet", "contrastive", "infonce", "snn")
TRIPLET_KEYS = ("anchor", "positive", "negative")


class TripletCriterion(nn.Module):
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
        super().__init__()
        if loss not in LOSSES:
            raise ValueError(f"objective.criterion.loss: expected one of {LOSSES}, got {loss!r}")
        self.loss = loss
        self.margin, self.distance, self.temperature = margin, distance, temperature
        self.pos_margin, self.neg_margin = pos_margin, neg_margin

    def forward(
        self, encoder: nn.Module, batch: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Scores ``batch[k]``: (B, C, H, W) uint8 frames under each of the triplet keys."""
        # One forward over all three keeps batch-norm statistics shared and beats three calls.
        frames = torch.cat([batch[k] for k in TRIPLET_KEYS])
        return {"loss": self.score(*encoder(to_float_image(frames)).chunk(3))}

    def score(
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


class ReconstructionCriterion(nn.Module):
    """Reconstructs a binary target map from the embedding (thesis eq. 2.1, BCE from logits).

    Args:
        decoder: maps embeddings (B, D) to logits (B, C, H, W), e.g. ``BEVDecoder``.
    """

    def __init__(self, decoder: nn.Module) -> None:
        super().__init__()
        self.decoder = decoder

    def forward(
        self, encoder: nn.Module, batch: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Scores ``batch["image"]`` (B, C, H, W) uint8 against ``batch["target"]`` (B, C', H', W')
        binary maps."""
        logits = self.decoder(encoder(to_float_image(batch["image"])))
        loss = objectives.bce_reconstruction_loss(logits, batch["target"].to(logits.dtype))
        return {"loss": loss}
