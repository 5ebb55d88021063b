"""Weights & Biases that never blocks on the network."""

from __future__ import annotations

import os
from pathlib import Path

from lightning.pytorch.loggers import WandbLogger

MODES = ("auto", "online", "offline")


def wandb_logger(
    *, project: str, save_dir: str | Path, name: str | None = None, mode: str = "auto"
) -> WandbLogger:
    """Builds a W&B logger writing under ``save_dir/wandb``.

    Args:
        project: W&B project name.
        save_dir: the run directory.
        name: display name of the run.
        mode: ``auto`` is online only when ``WANDB_API_KEY`` is set, else offline (sync later with
            ``wandb sync``); ``online`` and ``offline`` force a mode.

    Returns:
        The Lightning logger.
    """
    if mode not in MODES:
        raise ValueError(f"logger.wandb.mode: expected one of {MODES}, got {mode!r}")
    offline = mode == "offline" or (mode == "auto" and not os.environ.get("WANDB_API_KEY"))
    return WandbLogger(project=project, save_dir=str(save_dir), name=name, offline=offline)
