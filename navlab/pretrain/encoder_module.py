"""The encoder-pretraining LightningModule with a pluggable objective."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from torch import nn


class EncoderPretrainModule(L.LightningModule):
    """Trains ``encoder`` with a pluggable criterion.

    The criterion is an ``nn.Module`` called as ``criterion(encoder, batch)`` that returns a dict
    of scalars with the loss under ``"loss"``; every entry is logged as ``train/<name>`` and
    ``val/<name>``. What a batch holds is the criterion's business: (anchor, positive, negative)
    frames for the metric objectives, (image, target) for reconstruction. Parameters of the
    criterion (a decoder, a projection head) are trained with the encoder's.

    Args:
        encoder: maps float images (B, C, H, W) in [0, 1] to embeddings (B, D).
        criterion: scores the encoder on a batch.
        optimizer: builds the optimizer from the parameters to train.
        lr_final_factor: the learning rate decays linearly from lr to lr * lr_final_factor over
            the run's optimizer steps (upstream VEP: linear decay).
    """

    def __init__(
        self,
        encoder: nn.Module,
        criterion: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer],
        *,
        lr_final_factor: float = 0.0,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.criterion = criterion
        self._make_optimizer = optimizer
        self.lr_final_factor = lr_final_factor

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
        optimizer = self._make_optimizer(self.parameters())
        end = self.lr_final_factor
        horizon: list[int] = []

        def factor(step: int) -> float:
            if step == 0:
                return 1.0
            # Asked lazily: estimating the run length builds the train dataloader, which must
            # happen after a resumed run has restored its loop state, not here.
            if not horizon:
                horizon.append(max(1, int(self.trainer.estimated_stepping_batches)))
            return 1.0 - (1.0 - end) * min(step, horizon[0]) / horizon[0]

        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
        schedule = {"scheduler": scheduler, "interval": "step"}
        return {"optimizer": optimizer, "lr_scheduler": schedule}
