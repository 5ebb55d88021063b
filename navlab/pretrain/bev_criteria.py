"""Criteria of the BEV perception model (thesis ch. 2), called as ``criterion(encoder, batch)``.

* :class:`BEVContrastiveCriterion`: the thesis's method, eq. 2.4, reconstruction + InfoNCE.
* :class:`VAECriterion`: the VAE baseline, eq. 2.2.
* :class:`BEVClassifierCriterion`: the ResNet 6-way road-class classifier baseline.
* :class:`ReconstructionCriterion`: BCE reconstruction alone (eq. 2.1); under
  ``EncoderPretrainModule(freeze_encoder=True)`` the decoder-only fit.

Batches come from the FPV/BEV datamodule: FPV frames (B, C, H, W) uint8 under the sampler's
keys, ``target`` (B, 1, S, S) the anchors' BEVs and ``label`` (B,) their road classes. A
criterion that reconstructs has ``bev_head()``: the module from the encoder's embedding (B, D)
to BEV logits (B, 1, S, S) that the BEV probes (:mod:`navlab.probes.bev_probe`) and planners
read, a :class:`BEVDecoder` whose ``config`` rebuilds it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from navlab import objectives
from navlab.encoders import BEVDecoder, to_float_image
from navlab.pretrain.criteria import TRIPLET_KEYS, _embed
from navlab.probes.bev_probe import bev_iou

ANCHOR = ("anchor",)


def _column(batch: dict[str, torch.Tensor], key: str, column: str) -> torch.Tensor:
    if key not in batch:
        raise KeyError(
            f"batch has no {key!r}: set data.datamodule.columns.{key}=[{column}, anchor]"
        )
    return batch[key]


class BEVContrastiveCriterion(nn.Module):
    """Contrastive with reconstruction, eq. 2.4: ``L_CR = L_R + beta * L_InfoNCE``.

    L_R is the mean per-cell BCE (eq. 2.1) of the anchor's BEV decoded from the anchor's
    embedding; L_InfoNCE (eq. 2.3) scores each anchor's positive against every negative of
    the batch (its own, drawn beyond the positive in time, and the other triplets'), by cosine
    similarity.

    Args:
        decoder: maps embeddings (B, D) to BEV logits (B, 1, S, S), e.g. ``BEVDecoder``.
        beta: weight of the InfoNCE term, >= 0.
        temperature: InfoNCE temperature, > 0.
    """

    def __init__(self, decoder: nn.Module, *, beta: float = 1.0, temperature: float = 0.1) -> None:
        super().__init__()
        if beta < 0:
            raise ValueError(f"objective.criterion.beta: expected >= 0, got {beta}")
        if temperature <= 0:
            raise ValueError(f"objective.criterion.temperature: expected > 0, got {temperature}")
        self.decoder, self.beta, self.temperature = decoder, beta, temperature

    def forward(
        self, encoder: nn.Module, batch: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Scores anchor/positive/negative frames with ``batch["target"]`` the anchors' BEVs.

        Returns:
            ``loss``, ``reconstruction`` (L_R), ``infonce`` and ``iou`` (occupied cells, batch).
        """
        anchor, positive, negative = _embed(encoder, batch, TRIPLET_KEYS)
        logits = self.decoder(anchor)
        target = _column(batch, "target", "bev").to(logits.dtype)
        reconstruction = objectives.bce_reconstruction_loss(logits, target)
        infonce = objectives.info_nce_loss(anchor, positive, negative, temperature=self.temperature)
        return {
            "loss": reconstruction + self.beta * infonce,
            "reconstruction": reconstruction,
            "infonce": infonce,
            "iou": bev_iou(logits.detach(), target),
        }

    def bev_head(self) -> nn.Module:
        """The decoder: embedding (B, D) -> BEV logits (B, 1, S, S)."""
        return self.decoder


class VAECriterion(nn.Module):
    """The VAE baseline, eq. 2.2: ``L_ELBO = L_R + beta * KL[N(mu, sigma^2) || N(0, 1)]``.

    Linear heads map the encoder's embedding to the posterior mean and log-variance; a sample
    ``z = mu + sigma * eps`` (torch's global generator, which Lightning seeds) is decoded to the
    anchor's BEV. Both terms are summed per sample and averaged over the batch
    (:func:`~navlab.objectives.elbo_loss`). The mean head and the decoder form one
    :class:`BEVDecoder` with ``latent_dim``, so :meth:`bev_head` decodes through ``mu``.

    Args:
        embedding_dim: the encoder's embedding size.
        latent_dim: size of z (upstream: 32).
        bev_size: side of the BEV.
        beta: weight of the KL term, >= 0.
        base_channels: the decoder's widest feature map.
    """

    def __init__(
        self,
        embedding_dim: int,
        *,
        latent_dim: int = 32,
        bev_size: int = 64,
        beta: float = 1.0,
        base_channels: int = 256,
    ) -> None:
        super().__init__()
        if beta < 0:
            raise ValueError(f"objective.criterion.beta: expected >= 0, got {beta}")
        self.beta = beta
        self.head = BEVDecoder(
            embedding_dim, bev_size, base_channels=base_channels, latent_dim=latent_dim
        )
        self.logvar = nn.Linear(embedding_dim, latent_dim)

    def forward(
        self, encoder: nn.Module, batch: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Scores ``batch["anchor"]`` frames with ``batch["target"]`` their BEVs.

        Returns:
            ``loss`` (negative ELBO), ``reconstruction`` (its per-sample BCE sum), ``kl``
            (per-sample KL) and ``iou`` (occupied cells of the BEV decoded from ``mu``).
        """
        (embedding,) = _embed(encoder, batch, ANCHOR)
        mu, logvar = self.head.to_latent(embedding), self.logvar(embedding)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        logits = self.head.decode(z)
        target = _column(batch, "target", "bev").to(logits.dtype)
        loss = objectives.elbo_loss(logits, target, mu, logvar, beta=self.beta)
        with torch.no_grad():
            reconstruction = objectives.bce_reconstruction_loss(
                logits, target, reduction="sample_sum"
            )
            kl = objectives.elbo_loss(logits, target, mu, logvar, beta=1.0) - reconstruction
            iou = bev_iou(self.head.decode(mu), target)
        return {"loss": loss, "reconstruction": reconstruction, "kl": kl, "iou": iou}

    def bev_head(self) -> nn.Module:
        """Embedding (B, D) -> decoder(mu) BEV logits (B, 1, S, S)."""
        return self.head


class ClassifierHead(nn.Linear):
    """The classifier baseline's linear head, embedding (B, D) -> class logits (B, K); its
    ``config`` rebuilds it, so it is saved and loaded as an artifact (``classifier.pt``)."""

    @property
    def config(self) -> dict[str, object]:
        return {
            "_target_": f"{type(self).__module__}.{type(self).__qualname__}",
            "in_features": self.in_features,
            "out_features": self.out_features,
        }


class BEVClassifierCriterion(nn.Module):
    """The classifier baseline: a linear head on the embedding, cross-entropy on the road class.

    Args:
        embedding_dim: the encoder's embedding size.
        num_classes: road-layout classes (six in the thesis).
    """

    def __init__(self, embedding_dim: int, num_classes: int = 6) -> None:
        super().__init__()
        self.head = ClassifierHead(embedding_dim, num_classes)

    def forward(
        self, encoder: nn.Module, batch: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Scores ``batch["anchor"]`` frames against ``batch["label"]`` (B,) class ids.

        Returns:
            ``loss`` (cross-entropy) and ``accuracy`` (of the argmax class).
        """
        (embedding,) = _embed(encoder, batch, ANCHOR)
        logits = self.head(embedding)
        label = _column(batch, "label", "road_class").to(logits.device).long()
        return {
            "loss": F.cross_entropy(logits, label),
            "accuracy": (logits.detach().argmax(1) == label).float().mean(),
        }

    def classifier_head(self) -> nn.Module:
        """The linear head: embedding (B, D) -> class logits (B, num_classes)."""
        return self.head


class ReconstructionCriterion(nn.Module):
    """Reconstructs a binary target map from the embedding (thesis eq. 2.1, BCE from logits).

    With a frozen encoder (``objective=bev_decoder``) this is the thesis's decoder-only fit that
    gives Random / TCN / CLIP encoders a BEV reconstruction for planning.

    Args:
        decoder: maps embeddings (B, D) to logits (B, C, H, W), e.g. ``BEVDecoder``.
    """

    def __init__(self, decoder: nn.Module) -> None:
        super().__init__()
        self.decoder = decoder

    def forward(
        self, encoder: nn.Module, batch: dict[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Scores ``batch["anchor"]`` (B, C, H, W) uint8 frames against ``batch["target"]``
        (B, C', H', W') binary maps."""
        logits = self.decoder(encoder(to_float_image(batch["anchor"])))
        target = batch["target"].to(logits.dtype)
        loss = objectives.bce_reconstruction_loss(logits, target)
        return {"loss": loss, "iou": bev_iou(logits, target)}

    def bev_head(self) -> nn.Module:
        """The decoder: embeddings (B, D) -> BEV logits, saved as ``decoder.pt``."""
        return self.decoder
