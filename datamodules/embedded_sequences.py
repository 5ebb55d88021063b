"""Frozen-encoder embeddings of recorded play, served as windows of (z, action) sequences.

The memory model (thesis eqs. 2.5-2.6) learns on latents, not pixels: every frame is embedded
once by the frozen encoder, optionally cached on disk, and batches are windows of consecutive
frames inside one episode.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from datamodules.atari_play import EpochBatches
from navlab.encoders import load_encoder
from navlab.probes import embed_frames
from navlab.storage import FrameDataset, atomic_open, sha256_file

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EmbeddedFrames:
    """Every frame of the splits, embedded, with its action and episode bounds.

    Attributes:
        z: (N, D) float32 embeddings, the splits' frames one after another.
        action: (N, A) float32, the action applied at each frame (leading to the next one).
        starts: (E,) int64 first frame of each episode.
        ends: (E,) int64 end (exclusive) of each episode.
        content_hash: SHA-256 over the datasets' content hashes and the encoder artifact's
            bytes: equal hashes mean equal embeddings.
    """

    z: np.ndarray
    action: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    content_hash: str

    @property
    def dim(self) -> int:
        return int(self.z.shape[1])


def embed_dataset(
    encoder: torch.nn.Module, dataset: FrameDataset, *, batch_size: int, progress: bool = True
) -> np.ndarray:
    """Embeds every frame of ``dataset`` in order, reading ``batch_size`` frames at a time.

    Args:
        encoder: a frozen image encoder, (B, C, H, W) float in [0, 1] -> (B, D).
        dataset: the frames.
        batch_size: frames per read and per forward pass.
        progress: show a progress bar.

    Returns:
        (N, D) float32.
    """
    starts = range(0, len(dataset), batch_size)
    bar = tqdm(starts, desc=f"embedding {dataset.root.name}", unit="batch", disable=not progress)
    parts = [
        embed_frames(encoder, dataset.frames(np.arange(a, min(a + batch_size, len(dataset)))))
        for a in bar
    ]
    return np.concatenate(parts).astype(np.float32, copy=False)


class WindowBatches(Dataset):
    """Item i is a batch of windows drawn uniformly over every window start, from (seed, i) alone.

    Args:
        frames: the embedded frames.
        starts: (E,) first frames of the episodes to draw from, each at least ``window`` long.
        ends: (E,) their ends (exclusive).
        window: frames per window (T).
        batch_size: windows per batch (B).
        seed: base seed.
    """

    def __init__(
        self,
        frames: EmbeddedFrames,
        starts: np.ndarray,
        ends: np.ndarray,
        *,
        window: int,
        batch_size: int,
        seed: int,
    ) -> None:
        self.frames, self.window, self.batch_size, self.seed = frames, window, batch_size, seed
        self.starts = starts
        counts = ends - starts - window + 1  # window starts per episode
        self.cumulative = np.cumsum(counts)

    def window_starts(self, i: int) -> np.ndarray:
        """Returns the (B,) first frames of batch ``i``'s windows."""
        u = np.random.default_rng([self.seed, i]).integers(
            self.cumulative[-1], size=self.batch_size
        )
        episode = np.searchsorted(self.cumulative, u, side="right")
        before = np.concatenate([[0], self.cumulative[:-1]])[episode]
        return self.starts[episode] + u - before

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        """Returns batch ``i``: ``z`` (B, T, D) and ``action`` (B, T, A), float32."""
        idx = self.window_starts(i)[:, None] + np.arange(self.window)
        return {
            "z": torch.from_numpy(self.frames.z[idx]),
            "action": torch.from_numpy(self.frames.action[idx]),
        }


class EmbeddedSequenceDataModule(L.LightningDataModule):
    """Windows of frozen-encoder embeddings and actions of the datasets ``root/<split>``.

    ``seq_len`` is the number of one-step predictions per window (the LSTM's unroll), so a
    window holds T = seq_len + 1 consecutive frames of one episode and ``MDNRNN.loss`` scores
    seq_len transitions. Episodes shorter than that are left out. Episodes are split into
    train and validation by a seeded draw; batch i is a pure function of (seed, i).

    Args:
        root: directory holding one frame dataset per split (``navlab-data data=fpv_bev``).
        encoder_artifact: the frozen encoder (an ``encoder.pt`` of ``navlab-pretrain``).
        splits: dataset names under ``root`` whose frames are used, one after another.
        seq_len: predictions per window; windows hold seq_len + 1 frames.
        batch_size: windows per batch.
        val_fraction: share of the usable episodes held out for validation.
        seed: fixes the split and every batch.
        batches_per_epoch: default: train frames // (batch_size * (seq_len + 1)), about one
            pass over the data.
        val_batches: validation batches (fixed across the run).
        embed_batch_size: frames per forward pass while embedding.
        cache_dir: where the (N, D) float32 embeddings of each split are kept as .npy, named by
            the dataset's content hash and the artifact's SHA-256; None: embed every time.
        progress: show a progress bar while embedding.
    """

    def __init__(
        self,
        root: str | Path,
        encoder_artifact: str | Path,
        *,
        splits: Sequence[str] = ("train",),
        seq_len: int = 32,
        batch_size: int = 16,
        val_fraction: float = 0.1,
        seed: int = 0,
        batches_per_epoch: int | None = None,
        val_batches: int = 4,
        embed_batch_size: int = 256,
        cache_dir: str | Path | None = None,
        progress: bool = True,
    ) -> None:
        super().__init__()
        if not splits:
            raise ValueError("data.splits: expected at least one split")
        if seq_len < 1:
            raise ValueError(f"data.datamodule.seq_len: expected >= 1, got {seq_len}")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"data.datamodule.val_fraction: expected [0, 1), got {val_fraction}")
        self.root, self.encoder_artifact = Path(root), Path(encoder_artifact)
        self.splits, self.seq_len = list(splits), seq_len
        self.batch_size, self.val_fraction, self.seed = batch_size, val_fraction, seed
        self.batches_per_epoch, self.val_batches = batches_per_epoch, val_batches
        self.embed_batch_size = embed_batch_size
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.progress = progress
        self.frames: EmbeddedFrames | None = None
        self.train_set: WindowBatches | None = None

    def _open(self, split: str) -> FrameDataset:
        try:
            return FrameDataset(self.root / split)
        except FileNotFoundError as err:
            raise FileNotFoundError(f"{err} (record it first: navlab-data data=fpv_bev)") from None

    def _embeddings(
        self, dataset: FrameDataset, encoder_sha: str, load: Callable[[], torch.nn.Module]
    ) -> np.ndarray:
        """Returns the dataset's (N, D) embeddings, from the cache when it holds them."""
        path = None
        if self.cache_dir is not None:
            path = self.cache_dir / f"{dataset.content_hash[:16]}-{encoder_sha[:16]}.npy"
            if path.is_file():
                z = np.load(path)
                if z.ndim == 2 and len(z) == len(dataset) and z.dtype == np.float32:
                    return z
                log.warning(
                    "%s: holds %s %s, not (%d, D) float32; re-embedding",
                    path,
                    z.dtype,
                    z.shape,
                    len(dataset),
                )
        encoder = load()
        channels = getattr(encoder, "in_channels", None)
        if channels is not None and dataset.frame_shape[0] != channels:
            raise ValueError(
                f"data.encoder_artifact: {self.encoder_artifact} takes {channels}-channel frames, "
                f"{dataset.root} holds frames of shape {tuple(dataset.frame_shape)}"
            )
        z = embed_dataset(
            encoder, dataset, batch_size=self.embed_batch_size, progress=self.progress
        )
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_open(path, "wb") as f:
                np.save(f, z)
        return z

    def prepare(self) -> EmbeddedFrames:
        """Embeds (once) and returns the frames of every split; errors name a missing dataset."""
        if self.frames is not None:
            return self.frames
        if not self.encoder_artifact.is_file():
            raise FileNotFoundError(
                f"data.encoder_artifact: no encoder artifact at {self.encoder_artifact}"
            )
        encoder_sha = sha256_file(self.encoder_artifact)
        encoder: list[torch.nn.Module] = []

        def load() -> torch.nn.Module:
            # Loaded only when some split is not cached.
            if not encoder:
                encoder.append(load_encoder(self.encoder_artifact))
            return encoder[0]

        digest = hashlib.sha256()
        z, action, starts, ends, offset = [], [], [], [], 0
        for split in self.splits:
            dataset = self._open(split)
            digest.update(dataset.content_hash.encode())
            z.append(self._embeddings(dataset, encoder_sha, load))
            action.append(np.asarray(dataset.column("action"), dtype=np.float32))
            s, e = dataset.episodes()
            starts.append(s + offset)
            ends.append(e + offset)
            offset += len(dataset)
        digest.update(encoder_sha.encode())
        self.frames = EmbeddedFrames(
            z=np.concatenate(z),
            action=np.concatenate(action),
            starts=np.concatenate(starts),
            ends=np.concatenate(ends),
            content_hash=digest.hexdigest(),
        )
        return self.frames

    def split(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """Returns ((starts, ends) of train, (starts, ends) of val) over the usable episodes.

        Raises:
            ValueError: no episode holds seq_len + 1 frames.
        """
        frames = self.prepare()
        lengths = frames.ends - frames.starts
        usable = np.flatnonzero(lengths >= self.seq_len + 1)
        if len(usable) == 0:
            raise ValueError(
                f"data.datamodule.seq_len: windows of seq_len + 1 = {self.seq_len + 1} frames "
                f"need a longer episode; the longest in {self.root} {self.splits} has "
                f"{int(lengths.max(initial=0))} frames"
            )
        if len(usable) < len(lengths):
            dropped = int(lengths[lengths < self.seq_len + 1].sum())
            log.info(
                "%d episodes (%d frames) are shorter than seq_len + 1 = %d and left out",
                len(lengths) - len(usable),
                dropped,
                self.seq_len + 1,
            )
        val = np.zeros(len(usable), dtype=bool)
        if len(usable) > 1 and self.val_fraction > 0:
            n_val = min(max(int(round(self.val_fraction * len(usable))), 1), len(usable) - 1)
            rng = np.random.default_rng([self.seed, 0x5EED])
            val[rng.choice(len(usable), size=n_val, replace=False)] = True
        return tuple((frames.starts[usable[m]], frames.ends[usable[m]]) for m in (~val, val))

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is not None:
            return
        frames = self.prepare()
        (train_starts, train_ends), (val_starts, val_ends) = self.split()
        common = dict(window=self.seq_len + 1, batch_size=self.batch_size)
        self.train_set = WindowBatches(frames, train_starts, train_ends, seed=self.seed, **common)
        n_train = int((train_ends - train_starts).sum())
        per_epoch = self.batches_per_epoch or max(
            1, n_train // (self.batch_size * (self.seq_len + 1))
        )
        self.train_order = EpochBatches(per_epoch)
        self.val_set = None
        if len(val_starts):
            self.val_set = WindowBatches(frames, val_starts, val_ends, seed=self.seed + 1, **common)

    def _loader(self, dataset: WindowBatches, order: Sampler[int] | range) -> DataLoader:
        # The embeddings are in memory: workers would only copy them.
        return DataLoader(dataset, batch_size=None, sampler=order)

    def train_dataloader(self) -> DataLoader:
        self.train_order.follow(self.trainer)
        return self._loader(self.train_set, self.train_order)

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            return []
        return self._loader(self.val_set, range(self.val_batches))
