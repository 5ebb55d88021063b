"""Tests compose the real root configs (conf/) with tiny overrides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, open_dict

from navlab.storage import ShardWriter

CONF = Path(__file__).resolve().parent.parent / "conf"


def group_options(group: str) -> list[str]:
    """The option names of a config group: the file names are the registry."""
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.fixture
def compose_cfg(tmp_path):
    """compose_cfg(root, overrides) -> the composed config, with paths under tmp_path."""

    def _compose(root: str, overrides: list[str] | None = None) -> DictConfig:
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            data_dir = f"++paths.data_dir={tmp_path / 'data'}"
            cfg = compose(root, overrides=[data_dir, *(overrides or [])])
        with open_dict(cfg):
            cfg.paths.output_dir = str(tmp_path / "run")
        return cfg

    yield _compose
    GlobalHydra.instance().clear()


@pytest.fixture
def one_torch_thread():
    """One torch thread, as navlab-rl and navlab-data run (conf/rl.yaml, conf/data.yaml threads):
    in-process RL tests that play ALE and run a CNN took 10-16x longer with 2 threads on 2 cores
    that another process also used."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


PLAY_COLUMNS = {"reward": np.float32, "terminal": bool, "truncated": bool, "episode": np.int64}


def write_game(root, episode_lengths, *, value_offset=0, frame_shape=(8, 8), shard_size=37):
    """Writes a synthetic play dataset whose frame i is filled with (value_offset + i) % 256."""
    with ShardWriter(
        root, frame_shape=frame_shape, columns=PLAY_COLUMNS, shard_size=shard_size
    ) as w:
        i = 0
        for ep, n in enumerate(episode_lengths):
            values = (value_offset + i + np.arange(n)) % 256
            frames = np.broadcast_to(values[:, None, None], (n, *frame_shape)).astype(np.uint8)
            terminal = np.zeros(n, bool)
            terminal[-1] = True
            w.extend(
                frames,
                reward=np.zeros(n, np.float32),
                terminal=terminal,
                truncated=np.zeros(n, bool),
                episode=np.full(n, ep),
            )
            i += n


def yaw_pose(yaw: float, x: float, y: float, z: float = 0.0) -> np.ndarray:
    """A 4x4 pose: a rotation of ``yaw`` radians about z, then the translation (x, y, z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [x, y, z]
    return T
