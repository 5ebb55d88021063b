"""How long a pretraining run is: epochs may be fractional (upstream VEP stopped early that way)."""

from __future__ import annotations

import math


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
