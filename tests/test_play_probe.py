import numpy as np
import pytest
import torch
from torch import nn

from datamodules.atari_play import PlayFrames
from navlab.probes import probe_play
from navlab.samplers import PlayIndex
from navlab.samplers.returns import index_returns
from navlab.storage import FrameDataset, ShardWriter

GAMMA = 0.9


class MeanPixel(nn.Module):
    """A "perfect" encoder for frames that show their own return as brightness."""

    def forward(self, x):  # (B, C, H, W) -> (B, 2)
        m = x.mean((1, 2, 3))[:, None]
        return torch.cat([m, m.square()], 1)


class Noise(nn.Module):
    def forward(self, x):  # (B, C, H, W) -> (B, 8), unrelated to the frame
        g = torch.Generator().manual_seed(int(x.sum().item() * 1000) % 2**31)
        return torch.randn(x.shape[0], 8, generator=g)


def _play(tmp_path):
    """Two games; rewards every 7 frames; each frame's brightness is 255 * its return."""
    lengths = [40, 35, 50, 45, 30, 55]
    n = sum(lengths)
    reward = (np.arange(n) % 7 == 6).astype(np.float32)
    ends = np.cumsum(lengths)
    starts = ends - lengths
    index = PlayIndex.from_episodes(starts, ends, reward=reward)
    values = index_returns(index, gamma=GAMMA)
    columns = {"reward": np.float32, "terminal": bool, "truncated": bool, "episode": np.int64}
    datasets = []
    for g in range(2):
        root = tmp_path / f"game{g}"
        with ShardWriter(root, frame_shape=(8, 8), columns=columns, shard_size=64) as w:
            for ep, (s, e) in enumerate(zip(starts, ends, strict=True)):
                frames = np.broadcast_to(np.round(255 * values[s:e])[:, None, None], (e - s, 8, 8))
                terminal = np.zeros(e - s, bool)
                terminal[-1] = True
                w.extend(
                    frames.astype(np.uint8),
                    reward=reward[s:e],
                    terminal=terminal,
                    truncated=np.zeros(e - s, bool),
                    episode=np.full(e - s, ep),
                )
        datasets.append(FrameDataset(root))
    frames = PlayFrames(datasets)
    full = frames.index()
    held = np.isin(np.arange(len(full.starts)), [2, 8])  # episode 2 of each game is held out
    split = [
        PlayIndex(full.starts[m], full.ends[m], full.task[m], full.reward, full.terminal)
        for m in (~held, held)
    ]
    return frames, split


def test_an_encoder_that_holds_the_return_scores_one_and_noise_does_not(tmp_path):
    frames, (train, held_out) = _play(tmp_path)
    names = ["A", "B"]
    good = probe_play(
        MeanPixel(), frames, train, held_out, task_names=names, gamma=GAMMA, plot_dir=tmp_path
    )
    bad = probe_play(Noise(), frames, train, held_out, task_names=names, gamma=GAMMA)
    for name in names:
        assert good[name]["r2"] > 0.99
        assert bad[name]["r2"] < 0.2
        # Frames after an episode's last reward have return 0 and are left out: episode 2 runs
        # 75..124 and its last reward (i % 7 == 6) is at 118, so 44 frames remain.
        assert good[name]["test_frames"] == 44
        assert (tmp_path / f"value_pca_{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_episode_bootstrap_resamples_whole_episodes():
    from navlab.probes.play_probe import BOOTSTRAP_DRAWS, episode_bootstrap_r2

    rng = np.random.default_rng(4)
    episode = np.repeat(np.arange(6), [30, 12, 25, 40, 8, 20])
    y = rng.normal(size=len(episode)) + episode
    prediction = y + rng.normal(scale=0.8, size=len(y))
    low, high = episode_bootstrap_r2(y, prediction, episode, seed=3)
    # The same draws done by hand: concatenate the drawn episodes' frames, R^2 of each draw.
    draws = np.random.default_rng([3, 0xB007])
    r2 = []
    for _ in range(BOOTSTRAP_DRAWS):
        frames = np.concatenate([np.flatnonzero(episode == e) for e in draws.integers(0, 6, 6)])
        t, p = y[frames], prediction[frames]
        if np.ptp(t) > 0:
            r2.append(1 - np.sum((t - p) ** 2) / np.sum((t - t.mean()) ** 2))
    assert (low, high) == pytest.approx(tuple(np.percentile(r2, [2.5, 97.5])), rel=1e-12)
    full = 1 - np.sum((y - prediction) ** 2) / np.sum((y - y.mean()) ** 2)
    assert low < full < high < 1
    assert episode_bootstrap_r2(y, y, episode) == (1.0, 1.0)
    assert all(np.isnan(episode_bootstrap_r2(y[:30], y[:30], episode[:30])))


def test_probe_results_carry_an_interval_over_held_out_episodes(tmp_path):
    frames, (train, held_out) = _play(tmp_path)
    result = probe_play(Noise(), frames, train, held_out, task_names=["A", "B"], gamma=GAMMA)
    # one held-out episode per game: no interval
    assert result["A"]["test_episodes"] == 1 and np.isnan(result["A"]["r2_low"])
