"""The encoder-pretraining LightningModule with a pluggable objective."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from torch import nn

from navlab.pretrain.schedule import linear_decay


class EncoderPretrainModule(L.LightningModule):
    """Trains ``encoder`` with a pluggable criterion.

    The criterion is an ``nn.Module`` called as ``criterion(encoder, batch)`` that returns a dict
    of scalars with the loss under ``"loss"``; every entry is logged as ``train/<name>`` and
    ``val/<name>``. What a batch holds is the criterion's business: (anchor, positive, negative)
    frames for the metric objectives, (image, target) for reconstruction. Parameters of the
    criterion (a decoder, a projection head) are trained with the encoder's, or alone with
    ``freeze_encoder`` (the thesis's decoder-only fit on a random, TCN or CLIP encoder).

    Args:
        encoder: maps float images (B, C, H, W) in [0, 1] to embeddings (B, D).
        criterion: scores the encoder on a batch.
        optimizer: builds the optimizer from the parameters to train.
        lr_final_factor: the learning rate decays linearly from lr to lr * lr_final_factor over
            the run's optimizer steps (upstream VEP: linear decay).
        freeze_encoder: train only the criterion's parameters; the encoder gets no gradients
            and stays in eval mode, so its batch-norm statistics do not move either.

    Raises:
        ValueError: ``freeze_encoder`` with a criterion that has no parameters.
    """

    def __init__(
        self,
        encoder: nn.Module,
        criterion: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer],
        *,
        lr_final_factor: float = 0.0,
        freeze_encoder: bool = False,
    ) -> None:
        super().__init__()
        if freeze_encoder and next(criterion.parameters(), None) is None:
            raise ValueError(
                f"objective.freeze_encoder: {type(criterion).__name__} has no parameters to train"
            )
        self.encoder = encoder
        self.criterion = criterion
        self._make_optimizer = optimizer
        self.lr_final_factor = lr_final_factor
        self.freeze_encoder = freeze_encoder
        if freeze_encoder:
            encoder.requires_grad_(False)
            encoder.eval()

    def train(self, mode: bool = True) -> EncoderPretrainModule:
        super().train(mode)
        if self.freeze_encoder:
            # Lightning switches the whole module to train mode at every epoch start.
            self.encoder.eval()
        return self

    def _step(self, batch: dict[str, torch.Tensor], stage: str) -> torch.Tensor:
        terms = self.criterion(self.encoder, batch)
        for name, value in terms.items():
            self.log(f"{stage}/{name}", value, prog_bar=name == "loss")
        return terms["loss"]

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"])
        return self._step(batch, "train")

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._step(batch, "val")

    def configure_optimizers(self):
        return linear_decay(
            self._make_optimizer(
                self.criterion.parameters() if self.freeze_encoder else self.parameters()
            ),
            self.lr_final_factor,
            lambda: self.trainer.estimated_stepping_batches,
        )
