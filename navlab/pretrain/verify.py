"""Checks that a written encoder artifact rebuilds the encoder that wrote it."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from navlab.encoders import load_encoder


def check_artifact(
    encoder: nn.Module, path: str | Path, *, in_channels: int, size: int = 84, seed: int = 0
) -> float:
    """Embeds one fixed batch with ``encoder`` and with ``load_encoder(path)``.

    Args:
        encoder: the trained encoder (its mode is restored afterwards).
        path: the artifact written from it.
        in_channels: channels of the encoder input.
        size: height and width of the fixed batch.
        seed: fixes the batch.

    Returns:
        The largest absolute difference between the two embeddings (0.0 when the artifact is true).
    """
    gen = torch.Generator().manual_seed(seed)
    batch = torch.rand(4, in_channels, size, size, generator=gen)  # (4, C, H, W) in [0, 1)
    was_training = encoder.training
    encoder.eval()
    with torch.inference_mode():
        before = encoder(batch)
        after = load_encoder(path)(batch)
    encoder.train(was_training)
    return float((before - after).abs().max())
