"""Smoke checks of benchmarks/bev_modules.py's helpers at tiny sizes (no timing asserts)."""

import itertools

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from benchmarks import bev_modules as bm
from navlab.encoders import NatureCNN


def test_batch_indices_cover_every_scene_and_wrap() -> None:
    got = bm.batch_indices(5, 2)
    assert [b.tolist() for b in got] == [[0, 1], [2, 3], [4, 0]]
    assert [b.tolist() for b in bm.batch_indices(3, 1)] == [[0], [1], [2]]
    with pytest.raises(ValueError, match="batch_indices"):
        bm.batch_indices(3, 0)


def test_latency_statistics_on_a_fake_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [0.0]
    durations_ms = itertools.chain([100.0] * 2, range(1, 11), itertools.repeat(1000.0))
    monkeypatch.setattr(bm.time, "perf_counter", lambda: clock[0])

    def call() -> None:
        clock[0] += next(durations_ms) / 1e3

    # 2 warm-up calls (100 ms, untimed), then timed calls until 9 ms have passed: 1..4 ms
    # add up to 10 ms, but min_calls=10 asks for 1..10.
    result = bm.latency(call, seconds=0.009, warmup=2, min_calls=10)
    assert result["calls"] == 10
    assert result["median_ms"] == pytest.approx(5.5)
    assert result["p90_ms"] == pytest.approx(9.1)  # linear interpolation between 9 and 10


def test_threads_sets_and_restores() -> None:
    before = torch.get_num_threads(), bm.cv2.getNumThreads()
    with bm.threads(1):
        assert torch.get_num_threads() == 1
        assert bm.cv2.getNumThreads() == 1
    assert (torch.get_num_threads(), bm.cv2.getNumThreads()) == before


def test_scenes_shapes_and_goal_range() -> None:
    scenes = bm.make_scenes(4, seed=1)
    assert scenes.fpv.shape == (4, 3, 84, 84) and scenes.fpv.dtype == torch.float32
    assert scenes.fpv.min() >= 0.0 and scenes.fpv.max() <= 1.0
    assert scenes.bev.shape == (4, 64, 64) and scenes.bev.dtype == bool
    # Road poses: some cells free, some blocked.
    assert 0.0 < scenes.bev.mean() < 1.0
    distance = np.hypot(*scenes.goal_m.T)
    assert ((distance >= bm.GOAL_RANGE_M[0]) & (distance <= bm.GOAL_RANGE_M[1])).all()
    assert scenes.goal_obs.shape == (4, 3) and scenes.goal_obs.abs().max() <= 1.0


def test_policy_actor_is_one_linear_layer_over_embedding_and_goal() -> None:
    actor = bm.policy_actor(5)
    linears = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(8, 2)]
    with torch.no_grad():
        out = actor(TensorDict({"embedding": torch.randn(3, 8) * 100}, batch_size=[3]))
    assert out["action"].shape == (3, 2)
    assert out["action"].abs().max() <= 1.0


@pytest.mark.parametrize("batch", [1, 2])
def test_every_call_runs(batch: int) -> None:
    torch.manual_seed(0)
    scenes = bm.make_scenes(3)
    system = bm.System.build(4, num_anchors=6)
    calls = bm.all_calls([system], NatureCNN(in_channels=3).eval(), scenes, batch)
    assert len(calls) == 11
    assert "ASC l2, 6 anchors (D=4)" in calls
    with torch.inference_mode():
        outputs = {name: (call(), call()) for name, call in calls.items()}
    rl = outputs["RL path: encoder+ASC+TSC+policy (D=4)"][1]
    assert rl["action"].shape == (batch, 2)
    # The RL path's TSC snaps to the anchors, so the policy reads an anchor.
    embedding = rl["embedding"][:, :4]
    assert torch.cdist(embedding, system.asc["l2"].anchors).min(dim=1).values.max() < 1e-6
    planning = outputs["planning path: encoder+decoder+planner (D=4)"][1]
    assert planning.shape == (batch, 64, 64) and planning.dtype == bool


def test_markdown_table_formats_median_and_p90_and_flags_busy_cells() -> None:
    rows = {
        "enc": {
            "batch1_1thread": {"median_ms": 28.44, "p90_ms": 30.1, "other_cores": 0.0},
            "batch1_all_cores": {"median_ms": 0.0123, "p90_ms": 0.5, "other_cores": None},
            "batch32_all_cores": {"median_ms": 10.0, "p90_ms": 11.0, "frames_per_s": 3200.4},
        }
    }
    expected = [
        "| module | ms batch 1 (1 thread) | ms batch 1 (2 threads) | frames/s batch 32 |",
        "|---|---|---|---|",
        "| enc | 28.4 (30.1) | 0.0123 (0.5) | 3,200 |",
    ]
    assert bm.markdown_table(rows, cores=2, batch=32).splitlines() == expected
    rows["enc"]["batch1_all_cores"]["other_cores"] = bm.BUSY_CORES + 0.01
    lines = bm.markdown_table(rows, cores=2, batch=32).splitlines()
    assert lines[2] == "| enc | 28.4 (30.1) | 0.0123 (0.5) * | 3,200 |"
    assert lines[-1].startswith("\\* other processes")


def test_other_load_subtracts_this_process(monkeypatch: pytest.MonkeyPatch) -> None:
    readings = iter([(10.0, 1.0), (13.0, 2.5)])  # (all, own) CPU seconds
    clock = iter([0.0, 2.0])
    monkeypatch.setattr(bm, "cpu_seconds", lambda: next(readings))
    monkeypatch.setattr(bm.time, "perf_counter", lambda: next(clock))
    # 3 CPU seconds in all, 1.5 of them ours, over 2 s of wall time.
    assert bm.OtherLoad().cores() == pytest.approx(0.75)
