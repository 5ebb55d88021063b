"""FPV/BEV recordings of the procedural town (``root/<split>``) as sampled batches.

The datasets have the play layout (``episode``, ``reward``, ``terminal``, ``truncated``) with
(3, H, W) FPV frames, so the Atari module samples them: ``games`` are the split names, and
``columns`` adds the per-frame BEV or road class at a frame key's indices, e.g.
``{"target": ("bev", "anchor"), "label": ("road_class", "anchor")}``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from datamodules.atari_play import AtariPlayDataModule, SamplerFactory


class FPVBEVDataModule(AtariPlayDataModule):
    """:class:`AtariPlayDataModule` over FPV/BEV split datasets (``games`` = split names).

    Args:
        root: directory holding one dataset per split.
        sampler: builds the index sampler from a split's episodes.
        games: the splits to train on (each split is one task).
        **kwargs: the other :class:`AtariPlayDataModule` arguments (``columns``, ``batch_size``,
            ``frame_stack``, ``val_fraction``, ``seed``, ...).
    """

    record_hint = "record it first: navlab-data data=fpv_bev, with {name} a key of data.towns"

    def __init__(
        self,
        root: str | Path,
        sampler: SamplerFactory,
        *,
        games: Sequence[str] = ("train",),
        **kwargs: Any,
    ) -> None:
        super().__init__(root, games, sampler, **kwargs)
