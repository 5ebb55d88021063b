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


def _embed(
    encoder: nn.Module, batch: dict[str, torch.Tensor], keys: tuple[str, ...]
) -> tuple[torch.Tensor, ...]:
    """Embeds the uint8 frames (B, C, H, W) under ``keys`` in one forward pass.

    One pass keeps batch-norm statistics shared across the keys and beats one call per key.
    """
    frames = torch.cat([batch[k] for k in keys])
    return encoder(to_float_image(frames)).chunk(len(keys))


class TripletCriterion(nn.Module):
    """Scores (anchor, positive, negative) embeddings with a selectable metric loss.

    ``triplet`` is thesis eq. 3.1; ``contrastive`` (upstream default), ``infonce`` (eq. 3.2) and
    ``snn`` treat anchor i and positive i as one class and every negative as a class of its own.
    For InfoNCE every negative of the batch serves every anchor. With value groups (VEP), the
    triplet loss also takes eq. 3.4's cross-task terms: anchor i with the positive and negative
    of every triplet j of its group, so frames of different tasks at one value are pulled
    together.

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
        z = _embed(encoder, batch, TRIPLET_KEYS)
        return {"loss": self.score(*z, group=batch.get("group"))}

    def score(
        self,
        anchor: torch.Tensor,
        positive: torch.Tensor,
        negative: torch.Tensor,
        *,
        group: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Returns the scalar loss of embeddings of shape (B, D) each.

        ``group`` (B,) labels the triplets whose anchors and positives form one class for the
        label-based losses (VEP's value groups); by default each triplet is its own class.
        """
        if self.loss == "triplet":
            if group is not None:
                # Every (i, j) pair of one group, i == j included: eq. 3.4 in triplet form.
                g = group.to(anchor.device)
                i, j = torch.nonzero(g[:, None] == g[None, :], as_tuple=True)
                anchor, positive, negative = anchor[i], positive[j], negative[j]
            return objectives.triplet_loss(
                anchor, positive, negative, margin=self.margin, distance=self.distance
            )
        if self.loss == "infonce":
            return objectives.info_nce_loss(
                anchor, positive, negative, temperature=self.temperature
            )
        b = anchor.shape[0]
        ids = torch.arange(b, device=anchor.device) if group is None else group.to(anchor.device)
        # Negatives get labels of their own, above every group id.
        own = ids.max() + 1 + torch.arange(b, device=anchor.device)
        embeddings = torch.cat([anchor, positive, negative])
        labels = torch.cat([ids, ids, own])
        if self.loss == "contrastive":
            return objectives.contrastive_loss(
                embeddings, labels, pos_margin=self.pos_margin, neg_margin=self.neg_margin
            )
        return objectives.soft_nearest_neighbor_loss(
            embeddings, labels, temperature=self.temperature
        )


class VIPCriterion(nn.Module):
    """Value-Implicit Pretraining (Ma et al. 2023) on (start, t, t1, goal) frames.

    Args:
        gamma: discount of the implicit value function.
        eps: the stabiliser inside the log of the VIP loss.
    """

    frame_keys = ("start", "t", "t1", "goal")

    def __init__(self, *, gamma: float = 0.98, eps: float = 1e-8) -> None:
        super().__init__()
        self.gamma, self.eps = gamma, eps

    def forward(
        self, encoder: nn.Module, batch: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Scores frames (B, C, H, W) uint8 under each frame key, with ``batch["reward"]`` (B,)."""
        z = _embed(encoder, batch, self.frame_keys)
        reward = batch.get("reward")
        loss = objectives.vip_loss(
            *z,
            gamma=self.gamma,
            eps=self.eps,
            reward=None if reward is None else reward.to(z[0].dtype),
        )
        return {"loss": loss}
