"""Weights & Biases that never blocks on the network, and the run tags the dashboards show.

A run's ``tags`` config node (conf/rl.yaml, conf/pretrain.yaml) holds ``figure``, ``method``,
``task`` (the game or city) and ``seed``; W&B gets them as its group and ``key:value`` tags,
TensorBoard as the run's name. A resumed navlab run continues its W&B run: the run directory
keeps the W&B run id (:data:`RUN_ID_FILE`).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger

from navlab.storage.atomic import atomic_write_bytes

MODES = ("auto", "online", "offline")
NAME_KEYS = ("figure", "method", "task")  # the run name's parts, in order, before the seed
RUN_ID_FILE = "wandb/run_id"  # under the run directory: the id of the W&B run it logs to


def run_tags(tags: Mapping[str, Any] | None) -> list[str]:
    """The ``key:value`` strings of the tags that are set, e.g. ``["method:vep", "seed:0"]``."""
    return [f"{key}:{value}" for key, value in (tags or {}).items() if value is not None]


def run_name(tags: Mapping[str, Any] | None, task_name: str) -> str:
    """A run's name from its tags, e.g. ``fig3_3-vep-Phoenix-s0``.

    Args:
        tags: the run's tags (``figure``, ``method``, ``task``, ``seed``; None: unset).
        task_name: the name's stem when figure, method and task are all unset (``pretrain-s0``).

    Returns:
        The set ones of figure, method and task, then ``s<seed>``, joined by ``-``.
    """
    tags = tags or {}
    parts = [str(tags[k]) for k in NAME_KEYS if tags.get(k) is not None] or [task_name]
    if tags.get("seed") is not None:
        parts.append(f"s{tags['seed']}")
    return "-".join(parts)


def wandb_logger(
    *,
    project: str,
    save_dir: str | Path,
    name: str | None = None,
    mode: str = "auto",
    tags: Mapping[str, Any] | None = None,
    task_name: str = "run",
    resume: bool = False,
) -> WandbLogger:
    """Builds a W&B logger writing under ``save_dir/wandb``.

    The runs of one sweep share the group ``tags.figure`` (``task_name`` when unset), so the
    W&B UI can group and filter them into the figure.

    Args:
        project: W&B project name.
        save_dir: the run directory.
        name: display name of the run; None: :func:`run_name` of the tags.
        mode: ``auto`` is online only when ``WANDB_API_KEY`` is set, else offline (sync later with
            ``wandb sync``); ``online`` and ``offline`` force a mode.
        tags: the run's tags; the set ones become W&B tags (:func:`run_tags`).
        task_name: the app's task name, the group of untagged runs.
        resume: continue the W&B run whose id ``save_dir`` keeps (:data:`RUN_ID_FILE`), as a
            resumed navlab run does (W&B drops the steps it has already, so the checkpoint's
            replayed steps are not logged twice; offline, ``wandb sync`` uploads both parts to
            the one run); False, or no id kept: a new W&B run, its id kept.

    Returns:
        The Lightning logger (``wandb.init`` gets ``group`` and ``tags`` when it first logs).
    """
    if mode not in MODES:
        raise ValueError(f"logger.wandb.mode: expected one of {MODES}, got {mode!r}")
    import wandb

    # The jobs of a Hydra multirun share this process, and WandbLogger would attach this job
    # to the run the previous job left open.
    if wandb.run is not None:
        wandb.finish()
    offline = mode == "offline" or (mode == "auto" and not os.environ.get("WANDB_API_KEY"))
    figure = (tags or {}).get("figure")
    id_path = Path(save_dir) / RUN_ID_FILE
    run_id = id_path.read_text().strip() if resume and id_path.exists() else ""
    if not run_id:
        run_id = secrets.token_hex(6)  # W&B ids: lowercase letters and digits
        id_path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(id_path, run_id.encode())
    return WandbLogger(
        project=project,
        save_dir=str(save_dir),
        name=name or run_name(tags, task_name),
        offline=offline,
        group=task_name if figure is None else str(figure),
        tags=run_tags(tags),
        id=run_id,
        resume="allow",
    )


def tensorboard_logger(
    *,
    save_dir: str | Path,
    tags: Mapping[str, Any] | None = None,
    task_name: str = "run",
    purge_step: int | None = None,
) -> TensorBoardLogger:
    """Builds a TensorBoard logger writing under ``save_dir/tensorboard/<run name>``.

    TensorBoard shows the run as its :func:`run_name` (e.g. ``fig3_3-vep-Phoenix-s0``).

    Args:
        save_dir: the run directory.
        tags: the run's tags.
        task_name: the name's stem of an untagged run.
        purge_step: for a resumed run, the step after its checkpoint's: TensorBoard hides the
            events from it on that the interrupted run wrote (``SummaryWriter(purge_step=...)``);
            None: keep all.

    Returns:
        The Lightning logger.
    """
    return TensorBoardLogger(
        save_dir=str(save_dir),
        name="tensorboard",
        version=run_name(tags, task_name),
        default_hp_metric=False,
        **({} if purge_step is None else {"purge_step": purge_step}),
    )
