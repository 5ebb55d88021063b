"""Play data of one or more ALE games as sampled batches of frames (triplets and the like)."""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from navlab.samplers import PlayIndex
from navlab.storage import FrameDataset

SamplerFactory = Callable[..., object]
log = logging.getLogger(__name__)


class PlayFrames:
    """Several frame datasets seen as one index space (game g's frames follow game g-1's).

    Args:
        datasets: one dataset per game, in order.
    """

    def __init__(self, datasets: Sequence[FrameDataset]) -> None:
        self.datasets = list(datasets)
        sizes = [len(d) for d in self.datasets]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def index(self) -> PlayIndex:
        """Returns every episode in global indices; the task of an episode is its game's number."""
        starts, ends, task = [], [], []
        for g, (d, offset) in enumerate(zip(self.datasets, self.offsets, strict=False)):
            s, e = d.episodes()
            starts.append(s + offset)
            ends.append(e + offset)
            task.append(np.full(len(s), g, dtype=np.int64))
        return PlayIndex(
            starts=np.concatenate(starts),
            ends=np.concatenate(ends),
            task=np.concatenate(task),
            reward=np.concatenate([d.column("reward") for d in self.datasets]).astype(np.float32),
            # A truncated episode ends its returns as a terminal one does.
            terminal=np.concatenate(
                [d.column("terminal") | d.column("truncated") for d in self.datasets]
            ),
        )

    def stacked(self, indices: np.ndarray, k: int) -> np.ndarray:
        """Returns (N, k * C, H, W) uint8 frame stacks ending at the global ``indices`` (N,).

        C is 1 for grey (H, W) frames and 3 for (3, H, W) colour frames, oldest frame first.
        """
        which = np.searchsorted(self.offsets, indices, side="right") - 1
        shape = self.datasets[0].frame_shape
        out = np.empty((len(indices), k, *shape), dtype=np.uint8)
        for g in np.unique(which):
            sel = which == g
            out[sel] = self.datasets[g].stacked(indices[sel] - self.offsets[g], k=k)
        return out.reshape(len(indices), -1, *shape[-2:])

    def gather(self, column: str, indices: np.ndarray) -> np.ndarray:
        """Returns (N, *shape) values of the per-frame ``column`` at the global ``indices`` (N,)."""
        which = np.searchsorted(self.offsets, indices, side="right") - 1
        like = self.datasets[0].column(column)
        out = np.empty((len(indices), *like.shape[1:]), dtype=like.dtype)
        for g in np.unique(which):
            sel = which == g
            out[sel] = self.datasets[g].column(column)[indices[sel] - self.offsets[g]]
        return out

    @property
    def content_hash(self) -> str:
        """A hash over the member datasets' content hashes, in order."""
        h = hashlib.sha256()
        for d in self.datasets:
            h.update(d.content_hash.encode())
        return h.hexdigest()


class SampledBatches(Dataset):
    """Item i is a whole batch drawn by the sampler, a pure function of (seed, i).

    That makes a run reproducible whatever the number of workers, and lets a resumed run
    continue with exactly the batches it would have seen. Index arrays under the sampler's
    ``frame_keys`` become uint8 frame stacks (B, frame_stack, H, W); any other entry (labels,
    rewards) becomes a tensor as it is. ``columns`` adds per-frame dataset columns read at one
    frame key's indices: ``{"target": ("bev", "anchor")}`` puts the anchors' BEVs under
    ``"target"``, (B, 1, H, W) for a 2-D column (a channel axis added), (B, *shape) otherwise.

    Args:
        frames: the frame source.
        sampler: draws index arrays with ``sample(rng, n)``.
        batch_size: samples per batch.
        frame_stack: frames per observation (channels of the encoder input).
        seed: base seed.
        columns: batch key -> (dataset column, sampler frame key).

    Raises:
        ValueError: a column's frame key is not one of the sampler's, its batch key is, or a
            dataset lacks the column.
    """

    def __init__(
        self,
        frames: PlayFrames,
        sampler,
        *,
        batch_size: int,
        frame_stack: int,
        seed: int,
        columns: Mapping[str, tuple[str, str]] | None = None,
    ) -> None:
        self.frames, self.sampler = frames, sampler
        self.batch_size, self.frame_stack, self.seed = batch_size, frame_stack, seed
        self.columns = dict(columns or {})
        keys = tuple(sampler.frame_keys)
        for name, (column, key) in self.columns.items():
            where = f"data.datamodule.columns.{name}"
            if key not in keys:
                raise ValueError(f"{where}: frame key {key!r} is not one of the sampler's {keys}")
            if name in keys:
                raise ValueError(f"{where}: the batch key {name!r} is already a frame key")
            for d in frames.datasets:
                if column not in d.column_names:
                    raise ValueError(f"{where}: {d.root} has no column {column!r}")

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        """Returns batch ``i``."""
        drawn = self.sampler.sample(np.random.default_rng([self.seed, i]), self.batch_size)
        k = self.frame_stack
        batch = {
            key: torch.from_numpy(
                self.frames.stacked(v, k) if key in self.sampler.frame_keys else np.asarray(v)
            )
            for key, v in drawn.items()
        }
        for name, (column, key) in self.columns.items():
            if name in batch:
                raise ValueError(f"data.datamodule.columns.{name}: the sampler also draws {name!r}")
            values = self.frames.gather(column, drawn[key])
            batch[name] = torch.from_numpy(values[:, None] if values.ndim == 3 else values)
        return batch


class EpochBatches(Sampler[int]):
    """Batch ids ``epoch * num_batches + j`` for the epoch's batches j = start .. num_batches-1.

    Lightning calls ``set_epoch`` before each epoch; ``start`` > 0 continues an interrupted epoch.
    ``len`` stays the whole epoch, which is what Lightning counts a resumed epoch against.
    """

    def __init__(self, num_batches: int) -> None:
        self.num_batches, self.epoch, self.start = num_batches, 0, 0

    def set_epoch(self, epoch: int) -> None:
        if epoch != self.epoch:
            self.epoch, self.start = epoch, 0

    def follow(self, trainer) -> None:
        """Continues where ``trainer`` (a Lightning Trainer, or None) is: a resumed run gets the
        rest of its epoch, the batches it would have seen."""
        if trainer is None:
            return
        self.epoch = trainer.current_epoch
        # "processed": a checkpoint from on_train_batch_end has not counted "completed" yet.
        done = trainer.fit_loop.epoch_loop.batch_progress.current.processed
        self.start = done if done < self.num_batches else 0

    def __len__(self) -> int:
        return self.num_batches

    def __iter__(self):
        first = self.epoch * self.num_batches
        return iter(range(first + self.start, first + self.num_batches))


class AtariPlayDataModule(L.LightningDataModule):
    """Sampled batches over recorded play data of ``games`` (``root/<Game>`` each).

    Episodes are split into train and validation by a seeded draw per game.

    Args:
        root: directory holding one dataset per game.
        games: game names, e.g. ``["DemonAttack", "SpaceInvaders"]``.
        sampler: builds the index sampler from a split's :class:`PlayIndex`.
        frame_stack: frames per observation.
        batch_size: triplets per batch.
        val_fraction: share of each game's episodes held out for validation.
        num_workers: DataLoader worker processes.
        seed: fixes the split and every batch.
        batches_per_epoch: default: train frames // batch_size (one pass over the data).
        val_batches: validation batches (fixed across the run).
        columns: per-frame columns to add to each batch, batch key -> (column, frame key), as
            :class:`SampledBatches` takes them.
    """

    record_hint = "record it first: navlab-data data.games=[{name}]"

    def __init__(
        self,
        root: str | Path,
        games: Sequence[str],
        sampler: SamplerFactory,
        *,
        frame_stack: int = 1,
        batch_size: int = 32,
        val_fraction: float = 0.1,
        num_workers: int = 0,
        seed: int = 0,
        batches_per_epoch: int | None = None,
        val_batches: int = 8,
        columns: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        super().__init__()
        if not games:
            raise ValueError("data.games: expected at least one game")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"data.datamodule.val_fraction: expected [0, 1), got {val_fraction}")
        self.root, self.games = Path(root), list(games)
        self.make_sampler, self.frame_stack = sampler, frame_stack
        self.batch_size, self.val_fraction = batch_size, val_fraction
        self.num_workers, self.seed = num_workers, seed
        self.batches_per_epoch, self.val_batches = batches_per_epoch, val_batches
        self.columns: dict[str, tuple[str, str]] = {}
        for name, pair in (columns or {}).items():
            if isinstance(pair, str) or len(pair) != 2:
                raise ValueError(
                    f"data.datamodule.columns.{name}: expected [column, frame key], got {pair!r}"
                )
            self.columns[str(name)] = (str(pair[0]), str(pair[1]))
        self.frames: PlayFrames | None = None
        self.train_set: SampledBatches | None = None

    def prepare(self) -> PlayFrames:
        """Opens (once) and returns the frame source; errors name a missing or bad dataset."""
        if self.frames is None:
            datasets = []
            for game in self.games:
                try:
                    datasets.append(FrameDataset(self.root / game))
                except FileNotFoundError as err:
                    hint = self.record_hint.format(name=game)
                    raise FileNotFoundError(f"{err} ({hint})") from None
            self.frames = PlayFrames(datasets)
        return self.frames

    def split(self) -> tuple[PlayIndex, PlayIndex]:
        """Returns the (train, val) indices: each game's episodes drawn apart by the seed."""
        index = self.prepare().index()
        rng = np.random.default_rng([self.seed, 0x5EED])
        val = np.zeros(len(index.starts), dtype=bool)
        for g in range(len(self.games)):
            eps = np.flatnonzero(index.task == g)
            if len(eps) > 1 and self.val_fraction > 0:
                n_val = min(max(int(round(self.val_fraction * len(eps))), 1), len(eps) - 1)
                val[rng.choice(eps, size=n_val, replace=False)] = True
        return tuple(
            replace(index, starts=index.starts[m], ends=index.ends[m], task=index.task[m])
            for m in (~val, val)
        )

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is not None:
            return
        frames = self.prepare()
        train, val = self.split()
        n_train = int((train.ends - train.starts).sum())
        common = dict(
            batch_size=self.batch_size, frame_stack=self.frame_stack, columns=self.columns
        )
        self.train_set = SampledBatches(frames, self.make_sampler(train), seed=self.seed, **common)
        per_epoch = self.batches_per_epoch or max(1, n_train // self.batch_size)
        self.train_order = EpochBatches(per_epoch)
        self.val_set = None
        if len(val.starts):
            try:
                sampler = self.make_sampler(val)
            except ValueError as err:
                # A small split of sparse-reward play can hold nothing a value sampler can use.
                log.warning("no validation batches: %s", err)
            else:
                self.val_set = SampledBatches(frames, sampler, seed=self.seed + 1, **common)

    def _loader(self, dataset: SampledBatches, order: Sampler[int]) -> DataLoader:
        return DataLoader(dataset, batch_size=None, sampler=order, num_workers=self.num_workers)

    def train_dataloader(self) -> DataLoader:
        self.train_order.follow(self.trainer)
        return self._loader(self.train_set, self.train_order)

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            return []
        return self._loader(self.val_set, range(self.val_batches))
