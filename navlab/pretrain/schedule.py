"""How long a pretraining run is (epochs may be fractional: upstream VEP stopped early that way)
and how its learning rate falls over that length."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch


def training_length(
    max_epochs: float | None, max_steps: int, batches_per_epoch: int
) -> tuple[int, int]:
    """Turns possibly fractional ``max_epochs`` into Lightning's integer epochs and steps.

    Args:
        max_epochs: epochs to train, e.g. 0.25 for a quarter of the data; None or -1: unbounded.
        max_steps: optimizer steps to train; -1: unbounded.
        batches_per_epoch: batches in one pass over the training data.

    Returns:
        (max_epochs, max_steps) for ``lightning.Trainer``; the run stops at whichever comes first.
    """
    if batches_per_epoch < 1:
        raise ValueError(f"batches_per_epoch: expected >= 1, got {batches_per_epoch}")
    if max_epochs is None or max_epochs == -1:
        return -1, max_steps
    if max_epochs <= 0:
        raise ValueError(f"trainer.max_epochs: expected > 0 or -1, got {max_epochs}")
    if float(max_epochs).is_integer():
        return int(max_epochs), max_steps
    steps = math.ceil(max_epochs * batches_per_epoch)
    return math.ceil(max_epochs), steps if max_steps == -1 else min(steps, max_steps)


def linear_decay(
    optimizer: torch.optim.Optimizer, final_factor: float, total_steps: Callable[[], int]
) -> dict[str, Any]:
    """Lightning's ``configure_optimizers`` answer: lr falls linearly to lr * ``final_factor``.

    Args:
        optimizer: the optimizer whose learning rates decay.
        final_factor: the learning rate at the last step, as a share of the initial one.
        total_steps: returns the run's optimizer steps (e.g. the trainer's
            ``estimated_stepping_batches``). It is called at the first step that needs it, not
            here: estimating the run length builds the train dataloader, which must happen
            after a resumed run has restored its loop state.

    Returns:
        ``{"optimizer": ..., "lr_scheduler": {"scheduler": LambdaLR, "interval": "step"}}``.
    """
    horizon: list[int] = []

    def factor(step: int) -> float:
        if step == 0:
            return 1.0
        if not horizon:
            horizon.append(max(1, int(total_steps())))
        return 1.0 - (1.0 - final_factor) * min(step, horizon[0]) / horizon[0]

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
