"""The memory-pretraining LightningModule: the MDN-LSTM on frozen-encoder latents (eqs. 2.5-2.6)."""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch

from navlab.encoders.mdn_rnn import MDNRNN, mixture_mean
from navlab.pretrain.schedule import linear_decay


class MemoryPretrainModule(L.LightningModule):
    """Trains ``memory`` to predict z_{t+1} from (z_t, a_t) on windows of embedded play.

    A batch is ``{"z": (B, T, D), "action": (B, T, A)}`` where ``action[:, t]`` is the action
    taken at frame t (``EmbeddedSequenceDataModule``). The loss is ``MDNRNN.loss`` (eq. 2.6) and
    is logged as ``train/loss`` and ``val/loss``; ``val/mse`` is the mean squared error of the
    one-step prediction (the mixture mean, what ``MDNRNN.predict`` returns and TSC falls back
    on) against z_{t+1}, averaged over batch, steps and latent dimensions.

    Args:
        memory: the MDN-LSTM; its latent_dim must be the embeddings' D.
        optimizer: builds the optimizer from the parameters to train.
        lr_final_factor: the learning rate decays linearly from lr to lr * lr_final_factor over
            the run's optimizer steps, as in ``EncoderPretrainModule``.
    """

    def __init__(
        self,
        memory: MDNRNN,
        optimizer: Callable[..., torch.optim.Optimizer],
        *,
        lr_final_factor: float = 0.0,
    ) -> None:
        super().__init__()
        self.memory = memory
        self._make_optimizer = optimizer
        self.lr_final_factor = lr_final_factor

    def prediction_mse(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Mean squared error of the one-step mixture-mean prediction of z[:, 1:].

        Args:
            batch: ``z`` (B, T, D) and ``action`` (B, T, A), T >= 2.

        Returns:
            Scalar mean over B x (T - 1) x D.
        """
        z, a = batch["z"], batch["action"]
        log_pi, mu, _, _ = self.memory(z[:, :-1], a[:, :-1])
        return (mixture_mean(log_pi, mu) - z[:, 1:]).pow(2).mean()

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"])
        loss = self.memory.loss(batch["z"], batch["action"])
        self.log("train/loss", loss, prog_bar=True)
        return loss

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self.log("val/loss", self.memory.loss(batch["z"], batch["action"]), prog_bar=True)
        self.log("val/mse", self.prediction_mse(batch))

    def configure_optimizers(self):
        return linear_decay(
            self._make_optimizer(self.parameters()),
            self.lr_final_factor,
            lambda: self.trainer.estimated_stepping_batches,
        )
