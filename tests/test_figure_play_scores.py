"""navlab-figure figure=play_scores: the returns of the episodes each play dataset holds."""

import csv
import math

import numpy as np
import pytest
from conftest import run_cli

from navlab.figures.play_scores import episode_returns
from navlab.storage import FrameDataset, ShardWriter

COLUMNS = {"reward": np.float32, "terminal": bool, "truncated": bool, "episode": np.int64}
T_975_1 = 12.706204736  # Student t, 97.5% quantile, one degree of freedom


def _game(root, episodes, meta=None):
    """Episodes of (rewards, how it ends: 'terminal', 'truncated' or 'cut')."""
    with ShardWriter(root, frame_shape=(4, 4), columns=COLUMNS, shard_size=7, meta=meta) as w:
        for ep, (rewards, end) in enumerate(episodes):
            n = len(rewards)
            last = np.arange(n) == n - 1
            w.extend(
                np.zeros((n, 4, 4), np.uint8),
                reward=np.asarray(rewards, np.float32),
                terminal=last & (end == "terminal"),
                truncated=last & (end == "truncated"),
                episode=np.full(n, ep),
            )


def test_returns_of_ended_episodes_only(tmp_path):
    _game(tmp_path / "g", [([1, 0, 2], "terminal"), ([5, 5], "truncated"), ([9, 9, 9], "cut")])
    assert episode_returns(FrameDataset(tmp_path / "g")).tolist() == [3.0, 10.0]


def test_table_per_source_and_game(tmp_path):
    _game(
        tmp_path / "data" / "atari_play" / "Pong",
        [([1, 2], "terminal"), ([3, 4], "terminal")],
        meta={"agent": "sticky_fire"},
    )
    _game(
        tmp_path / "agent" / "atari_play" / "Pong",
        [([10], "terminal"), ([0], "cut")],
        meta={"agent": "policy", "policy_run": {"run_dir": "rl/random-Pong-s0"}},
    )
    out = run_cli(
        "navlab-figure",
        "figure=play_scores",
        f"runs={tmp_path}",
        "figure.sources=[data/atari_play,agent/atari_play]",
        f"hydra.run.dir={tmp_path / 'log'}",
    )
    assert out.returncode == 0, out.stderr
    with open(tmp_path / "play_scores.csv") as f:
        rows = list(csv.DictReader(f))
    # returns 3 and 7: mean 5, s = sqrt(8), half = t * s / sqrt(2)
    assert rows[0]["source"] == "data/atari_play" and rows[0]["episodes"] == "2"
    assert float(rows[0]["mean"]) == 5.0
    assert float(rows[0]["ci_half_width"]) == pytest.approx(T_975_1 * math.sqrt(8) / math.sqrt(2))
    assert rows[1]["agent"] == "policy (rl/random-Pong-s0)" and rows[1]["episodes"] == "1"
    assert rows[1]["ci_half_width"] == ""  # one episode: no interval
    text = (tmp_path / "play_scores.md").read_text()
    assert "| agent/atari_play | Pong | policy (rl/random-Pong-s0) | 2 | 1 | 10.0 ± - |" in text
    partial = run_cli(
        "navlab-figure",
        "figure=play_scores",
        f"runs={tmp_path}",
        "figure.sources=[data/atari_play,later]",
        f"out={tmp_path / 'partial'}",
        f"hydra.run.dir={tmp_path / 'log3'}",
    )
    assert partial.returncode == 0, partial.stderr
    text = (tmp_path / "partial" / "play_scores.md").read_text()
    assert "## Missing play data" in text and "later: no play dataset" in text
    bad = run_cli(
        "navlab-figure",
        "figure=play_scores",
        f"runs={tmp_path}",
        "figure.sources=[nothing]",
        f"hydra.run.dir={tmp_path / 'log2'}",
    )
    assert bad.returncode == 2 and "nothing: no play dataset" in bad.stderr
