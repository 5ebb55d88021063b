"""The encoder-pretraining LightningModule with a pluggable objective."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from torch import nn

from navlab.encoders import to_float_image

Criterion = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
TRIPLET_KEYS = ("anchor", "positive", "negative")


class EncoderPretrainModule(L.LightningModule):
    """Trains ``encoder`` on batches of (anchor, positive, negative) frames.

    Args:
        encoder: maps float images (B, C, H, W) in [0, 1] to embeddings (B, D).
        criterion: maps the three (B, D) embeddings to a scalar loss.
        optimizer: builds the optimizer from the encoder's parameters.
        lr_final_factor: the learning rate decays linearly from lr to lr * lr_final_factor over
            the run's optimizer steps (upstream VEP: linear decay).
    """

    def __init__(
        self,
        encoder: nn.Module,
        criterion: Criterion,
        optimizer: Callable[..., torch.optim.Optimizer],
        *,
        lr_final_factor: float = 0.0,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.criterion = criterion
        self._make_optimizer = optimizer
        self.lr_final_factor = lr_final_factor

    def _loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        # batch[k]: (B, C, H, W) uint8. One forward over all three keeps batch-norm statistics
        # shared and is faster than three calls.
        frames = torch.cat([batch[k] for k in TRIPLET_KEYS])
        z = self.encoder(to_float_image(frames))
        return self.criterion(*z.chunk(3))

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        loss = self._loss(batch)
        self.log("train/loss", loss, prog_bar=True)
        self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"])
        return loss

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self.log("val/loss", self._loss(batch), prog_bar=True)

    def configure_optimizers(self):
        optimizer = self._make_optimizer(self.encoder.parameters())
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
