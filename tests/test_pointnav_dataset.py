"""FPV + BEV play recorder: row contents against the renderers, 15 Hz rows, episode ends, resume."""

import math

import numpy as np
import pytest
from conftest import run_cli

from navlab.envs.pointnav import DiffDrive, make_town, render_bev, render_fpv
from navlab.envs.pointnav.dataset import GOAL_TOL_M, goal_in_robot_frame, record_fpv_bev
from navlab.storage import FrameDataset

TOWN = {"size": (3, 3), "tile_m": 12.0, "road_width_m": 5.0, "sidewalk_m": 1.0}
SEEDS = (3, 7)
ARGS = {
    "town_seeds": SEEDS,
    "seed": 0,
    "expert_fraction": 0.6,
    "fpv_size": 32,
    "bev_size": 16,
    "bev_metres": 12.0,
    "town_kwargs": TOWN,
    "shard_size": 256,
    "progress": False,
}
N = 1200


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return FrameDataset(record_fpv_bev(tmp_path_factory.mktemp("fb") / "d", num_frames=N, **ARGS))


@pytest.fixture(scope="module")
def towns():
    return {s: make_town(s, **TOWN) for s in SEEDS}


def test_shapes_and_dtypes(ds):
    assert len(ds) == N and tuple(ds.frame_shape) == (3, 32, 32)
    expected = {
        "bev": (np.uint8, (16, 16)),
        "pose": (np.float32, (3,)),
        "goal": (np.float32, (3,)),
        "action": (np.float32, (2,)),
        "road_class": (np.int64, ()),
        "town": (np.int64, ()),
        "expert": (np.bool_, ()),
        "reward": (np.float32, ()),
        "terminal": (np.bool_, ()),
        "truncated": (np.bool_, ()),
        "episode": (np.int64, ()),
        "step": (np.int32, ()),
    }
    assert sorted(ds.column_names) == sorted(expected)
    for name, (dtype, shape) in expected.items():
        col = ds.column(name)
        assert col.dtype == dtype and col.shape == (N, *shape), name
    assert ds.frames([0]).dtype == np.uint8
    assert set(np.unique(ds.column("bev"))) <= {0, 1}
    assert not ds.column("reward").any()


def test_views_match_renderers_at_stored_pose(ds, towns):
    pose, town, bev = ds.column("pose"), ds.column("town"), ds.column("bev")
    for i in (0, 1, 257, N // 2, N - 1):
        t = towns[int(town[i])]
        np.testing.assert_array_equal(bev[i], render_bev(t, pose[i], size=16, metres=12.0))
        fpv = render_fpv(t, pose[i], width=32, height=32).transpose(2, 0, 1)
        np.testing.assert_array_equal(ds.frames([i])[0], fpv)


def test_road_class_and_town_per_episode(ds, towns):
    pose, town, episode = ds.column("pose"), ds.column("town"), ds.column("episode")
    want = [towns[int(s)].road_class_at(*p) for s, p in zip(town, pose, strict=True)]
    np.testing.assert_array_equal(ds.column("road_class"), want)
    # towns cycle through town_seeds by episode
    np.testing.assert_array_equal(town, np.array(SEEDS)[episode % len(SEEDS)])


def test_episodes_are_contiguous_ordered_and_flagged_once(ds):
    starts, ends = ds.episodes()
    episode, step = ds.column("episode"), ds.column("step")
    terminal, truncated, expert = ds.column("terminal"), ds.column("truncated"), ds.column("expert")
    np.testing.assert_array_equal(episode[starts], np.arange(len(starts)))
    kinds = set()
    for a, b in zip(starts, ends, strict=True):
        np.testing.assert_array_equal(step[a:b], np.arange(b - a))
        assert len(set(expert[a:b])) == 1
        assert not (terminal[a : b - 1].any() or truncated[a : b - 1].any())
        assert terminal[b - 1] != truncated[b - 1]
        complete = b < N  # the last episode is cut by num_frames
        if complete:
            kinds.add(bool(expert[a]))
            # experts reach their goal; random trajectories have none to reach
            assert terminal[b - 1] == expert[a]
    assert kinds == {True, False}  # the fixture holds complete episodes of both kinds
    assert truncated[-1]


def test_rows_arrive_at_camera_rate(ds):
    starts, ends = ds.episodes()
    pose, expert = ds.column("pose").astype(np.float64), ds.column("expert")
    robot = DiffDrive()
    moves = []
    for a, b in zip(starts, ends, strict=True):
        d = np.linalg.norm(np.diff(pose[a:b, :2], axis=0), axis=1)
        # 50 Hz control, 15 Hz camera: 3 or 4 control steps between rows
        assert d.max() <= robot.max_linear * 4 / 50 + 1e-4
        if expert[a]:
            moves.append(d)
    assert moves
    # the expert cruises at 1.5 m/s: 0.09 or 0.12 m a row (0.03 at 50 Hz, 0.2 at 7.5 Hz)
    assert 1.5 * 3 / 50 - 1e-3 <= np.median(np.concatenate(moves)) <= 1.5 * 4 / 50 + 1e-3
    action = ds.column("action")
    assert (np.abs(action) <= [robot.max_linear, robot.max_angular]).all()


def test_goal_is_one_world_point_per_episode(ds):
    starts, ends = ds.episodes()
    pose, goal = ds.column("pose").astype(np.float64), ds.column("goal").astype(np.float64)
    np.testing.assert_allclose(goal[:, 2], np.arctan2(goal[:, 1], goal[:, 0]), atol=1e-5)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    world = pose[:, :2] + np.stack(
        [c * goal[:, 0] - s * goal[:, 1], s * goal[:, 0] + c * goal[:, 1]], 1
    )
    terminal = ds.column("terminal")
    for a, b in zip(starts, ends, strict=True):
        np.testing.assert_allclose(world[a:b], np.broadcast_to(world[a], (b - a, 2)), atol=1e-3)
        if terminal[b - 1]:
            # the last camera row is at most 3 (slow, near-goal) control steps before arrival
            assert np.hypot(*goal[b - 1, :2]) < GOAL_TOL_M + 0.1


def test_goal_in_robot_frame_by_hand():
    pose = np.array([[1.0, 2.0, math.pi / 2], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(
        goal_in_robot_frame(pose[:1], np.array([1.0, 5.0])), [[3.0, 0.0, 0.0]], atol=1e-12
    )
    # facing north, a goal to the west is to the left: a quarter turn counter-clockwise
    np.testing.assert_allclose(
        goal_in_robot_frame(pose[:1], np.array([0.0, 2.0])), [[0.0, 1.0, math.pi / 2]], atol=1e-12
    )
    np.testing.assert_allclose(
        goal_in_robot_frame(pose[1:], np.array([-1.0, 0.0])), [[-1.0, 0.0, math.pi]], atol=1e-12
    )


def test_deterministic(ds, tmp_path):
    again = FrameDataset(record_fpv_bev(tmp_path / "a", num_frames=N, **ARGS))
    assert again.content_hash == ds.content_hash
    other = FrameDataset(record_fpv_bev(tmp_path / "b", num_frames=N, **{**ARGS, "seed": 2}))
    assert other.content_hash != ds.content_hash


def test_resume_equals_one_run(ds, tmp_path):
    root = tmp_path / "r"
    record_fpv_bev(root, num_frames=300, **ARGS)
    first = FrameDataset(root)
    assert first.column("truncated")[-1] and first.column("step")[-1] > 0  # cut mid-episode
    record_fpv_bev(root, num_frames=700, **ARGS)
    record_fpv_bev(root, num_frames=N, **ARGS)
    assert FrameDataset(root).content_hash == ds.content_hash
    # asking for fewer frames than stored changes nothing
    record_fpv_bev(root, num_frames=100, **ARGS)
    assert len(FrameDataset(root)) == N and FrameDataset(root).content_hash == ds.content_hash


@pytest.mark.parametrize(
    ("change", "key"),
    [({"seed": 5}, "seed"), ({"town_seeds": (3,)}, "towns"), ({"bev_metres": 8.0}, "views")],
)
def test_resume_refuses_other_settings(tmp_path, change, key):
    root = tmp_path / "m"
    record_fpv_bev(root, num_frames=20, **ARGS)
    with pytest.raises(ValueError, match=f"cannot resume.*{key}="):
        record_fpv_bev(root, num_frames=40, **{**ARGS, **change})


def test_expert_fraction_extremes(tmp_path):
    for fraction in (0.0, 1.0):
        root = record_fpv_bev(
            tmp_path / str(fraction), num_frames=200, **{**ARGS, "expert_fraction": fraction}
        )
        assert (FrameDataset(root).column("expert") == bool(fraction)).all()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"town_seeds": ()}, "town_seeds: expected at least one"),
        ({"fpv_size": 0}, "fpv_size: expected an int >= 1"),
        ({"bev_size": 2.5}, "bev_size: expected an int >= 1"),
        ({"bev_metres": 0.0}, "bev_metres: expected > 0"),
        ({"expert_fraction": 1.5}, r"expert_fraction: expected a fraction in \[0, 1\]"),
        ({"episode_s": -1.0}, "episode_s: expected > 0"),
    ],
)
def test_bad_args(tmp_path, change, match):
    with pytest.raises(ValueError, match=match):
        record_fpv_bev(tmp_path / "x", num_frames=10, **{**ARGS, **change})
    assert not (tmp_path / "x").exists()


def navlab_data_fpv_bev(tmp_path, towns):
    return run_cli(
        "navlab-data",
        "data=fpv_bev",
        f"paths.data_dir={tmp_path}",
        f"hydra.run.dir={tmp_path / 'log'}",
        "data.frames_per_split=40",
        "data.fpv_size=32",
        "data.bev_size=16",
        "data.town.size=[3,3]",
        "data.town.tile_m=12.0",
        f"data.towns={towns}",
    )


def test_navlab_data_fpv_bev_writes_a_dataset_per_split(tmp_path):
    out = navlab_data_fpv_bev(tmp_path, "{train: [0, 1], heldout: [4]}")
    assert out.returncode == 0, out.stderr[-2000:]
    train = FrameDataset(tmp_path / "fpv_bev" / "train")
    heldout = FrameDataset(tmp_path / "fpv_bev" / "heldout")
    assert len(train) == len(heldout) == 40
    assert set(np.unique(train.column("town"))) <= {0, 1}
    assert set(np.unique(heldout.column("town"))) == {4}


def test_navlab_data_fpv_bev_refuses_a_heldout_town_that_is_not_unseen(tmp_path):
    # 3x3 town 9 repeats a tile neighbourhood of towns 0 and 1 (check_unseen_towns).
    out = navlab_data_fpv_bev(tmp_path, "{train: [0, 1], heldout: [9]}")
    assert out.returncode != 0
    assert "towns.heldout" in out.stderr and "seed 9" in out.stderr
    assert not (tmp_path / "fpv_bev").exists()
