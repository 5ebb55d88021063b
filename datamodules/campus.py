"""Campus sessions' frame datasets (``root/<name>``, navlab.campus.frames) as sampled batches.

The datasets have the play layout (one episode per sector and camera, rows in time order), so the
Atari module samples them with any play sampler (TCN, VEP, ...). Each sampler factory gets a
:class:`~navlab.campus.frames.CampusIndex`: a ``PlayIndex`` that also carries every frame's
camera and stamp, which :class:`~navlab.campus.frames.MultiViewSampler` needs for multi-view
batches. ``games`` are the dataset names; each is one task, so views never mix sessions.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from datamodules.atari_play import AtariPlayDataModule, SamplerFactory
from navlab.campus.frames import CampusIndex


class CampusDataModule(AtariPlayDataModule):
    """:class:`AtariPlayDataModule` over campus frame datasets (``games`` = dataset names).

    Args:
        root: directory holding one dataset per session.
        sampler: builds the index sampler from a split's :class:`CampusIndex`.
        games: the datasets to train on.
        **kwargs: the other :class:`AtariPlayDataModule` arguments (``batch_size``,
            ``frame_stack``, ``val_fraction``, ``seed``, ``columns``, ...).
    """

    record_hint = "make it first: navlab-data data=campus_frames data.name={name}"

    def __init__(
        self,
        root: str | Path,
        sampler: SamplerFactory,
        *,
        games: Sequence[str] = ("session",),
        **kwargs: Any,
    ) -> None:
        super().__init__(root, games, sampler, **kwargs)

    def split(self) -> tuple[CampusIndex, CampusIndex]:
        """The (train, val) split of the base class, with every frame's camera and stamp."""
        datasets = self.prepare().datasets
        camera, stamp = (
            np.concatenate([d.column(c) for d in datasets]) for c in ("camera", "stamp_ns")
        )
        return tuple(CampusIndex.of(index, camera, stamp) for index in super().split())
