"""Planner play data on StreetLearn cities: length bands, task completion, resume, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from test_streetlearn_env import grid_city

from navlab.envs.streetlearn.env import StreetLearnEnv
from navlab.envs.streetlearn.play import Planner, record_city_play
from navlab.storage import FrameDataset

TASK = {"goal_offset_m": [100.0, 80.0], "respawn_radius_m": 5.0, "view": [16, 16, 90.0]}


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    return grid_city(tmp_path_factory.mktemp("city"), cols=13, rows=11)


def episodes(root):
    ds = FrameDataset(root)
    starts, ends = ds.episodes()
    reward = ds.column("reward")
    return (
        ds,
        ends - starts,
        np.array([reward[a:b].sum() for a, b in zip(starts, ends, strict=True)]),
    )


def test_kept_episodes_lie_in_the_length_band(city, tmp_path):
    root = record_city_play(
        city,
        tmp_path / "p",
        num_frames=1500,
        env_kwargs=TASK,
        episode_steps=[60, 90],
        progress=False,
    )
    ds, lengths, _ = episodes(root)
    assert len(ds) == 1500 and tuple(ds.frame_shape) == (3, 16, 16)
    assert lengths[:-1].min() >= 60 and lengths.max() <= 90  # the last one is cut at 1500


def test_full_completion_reaches_the_goal_with_every_point(city, tmp_path):
    root = record_city_play(
        city,
        tmp_path / "p",
        num_frames=600,
        env_kwargs=TASK,
        completion=[1.0, 1.0],
        noise=0.0,
        progress=False,
    )
    ds, lengths, totals = episodes(root)
    terminal = ds.column("terminal")
    starts, ends = ds.episodes()
    done = terminal[ends[:-1] - 1]
    assert done.all() and (totals[:-1] == 15).all()
    # Noise-free, the planner moves only along shortest paths: one forward per edge.
    env = StreetLearnEnv(city, **TASK)
    env.reset(seed=0)
    shortest = len(env.graph.shortest_path(env.node, env.goal)) - 1
    forwards = (ds.column("action")[starts[0] : ends[0]] == 0).sum()
    assert forwards == shortest


def test_ten_percent_completion_earns_a_tenth_of_the_points(city, tmp_path):
    root = record_city_play(
        city,
        tmp_path / "p",
        num_frames=400,
        env_kwargs=TASK,
        completion=[0.1, 0.1],
        progress=False,
    )
    ds, _, totals = episodes(root)
    assert not ds.column("terminal").any() and ds.column("truncated").sum() == len(totals)
    # floor(15 * 0.1) = 1 point at least (so VEP's returns are not all zero), 2 at most.
    assert totals[:-1].min() >= 1.0 and totals.max() <= 2.0  # the last episode is cut short


def test_rows_carry_the_odometry_of_the_view(city, tmp_path):
    root = record_city_play(city, tmp_path / "p", num_frames=200, env_kwargs=TASK, progress=False)
    ds = FrameDataset(root)
    odometry, step = ds.column("odometry"), ds.column("step")
    np.testing.assert_allclose(odometry[step == 0], 0.0, atol=0.06)  # respawns within 5 m
    assert np.abs(odometry).max() > 0.5


def test_same_seed_same_data_and_resume_continues(city, tmp_path):
    a = record_city_play(city, tmp_path / "a", num_frames=500, env_kwargs=TASK, progress=False)
    b = record_city_play(city, tmp_path / "b", num_frames=500, env_kwargs=TASK, progress=False)
    assert FrameDataset(a).content_hash == FrameDataset(b).content_hash
    c = record_city_play(
        city, tmp_path / "c", num_frames=500, seed=1, env_kwargs=TASK, progress=False
    )
    assert FrameDataset(c).content_hash != FrameDataset(a).content_hash
    record_city_play(city, a, num_frames=800, env_kwargs=TASK, progress=False)
    ds = FrameDataset(a)
    assert len(ds) == 800
    np.testing.assert_array_equal(ds.frames(range(500)), FrameDataset(b).frames(range(500)))
    with pytest.raises(ValueError, match="cannot resume.*planner"):
        record_city_play(city, a, num_frames=900, env_kwargs=TASK, noise=0.3, progress=False)


def test_planner_turns_the_short_way_to_the_next_pano(city):
    env = StreetLearnEnv(city, **TASK)
    env.reset(seed=0)
    planner = Planner(env.graph, env.turns, np.random.default_rng(0), noise=0.0)
    node = env.graph.index["c5r5"]
    east = env.graph.index["c6r5"]
    assert planner.act(node, 90.0, east) == 0  # facing it: forward
    assert planner.act(node, 50.0, east) == 4  # 40 left of it: +20
    assert planner.act(node, 115.0, east) == 0  # 25 off, but no neighbour is nearer ahead
    assert planner.act(node, 130.0, east) == 3  # 40 right of it: -20
    north = env.graph.index["c5r6"]
    assert planner.act(node, 90.0, north) == 3  # 90 right of it: -20 is the biggest left turn


def test_bad_knobs_are_clear_errors(city, tmp_path):
    with pytest.raises(ValueError, match="completion: expected 0 < lo <= hi <= 1"):
        record_city_play(city, tmp_path / "x", num_frames=10, completion=[0.5, 1.2])
    with pytest.raises(ValueError, match="episode_steps: expected"):
        record_city_play(city, tmp_path / "x", num_frames=10, episode_steps=[50, 10])
    with pytest.raises(ValueError, match="no episode of 1-3 steps"):
        record_city_play(
            city,
            tmp_path / "x",
            num_frames=10,
            env_kwargs=TASK,
            episode_steps=[1, 3],
            progress=False,
        )
