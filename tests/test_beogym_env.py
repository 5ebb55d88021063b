"""navlab/BeoGym-v0: Gymnasium's checks, determinism per seed, a drive across two sector
boundaries (terrain, world continuity, the new sector's splat, prefetch), collisions, the reward,
truncation, the config, and bad arguments."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from beogym_scenes import SLOPE, sector_pose, write_scene
from conftest import run_cli
from gymnasium.utils.env_checker import check_env
from omegaconf import OmegaConf

import navlab.envs  # noqa: F401 - registers navlab/BeoGym-v0
from navlab.campus.sectors import relative_transform
from navlab.encoders import NatureCNN, save_encoder
from navlab.envs.beogym.env import BeoGymEnv
from navlab.envs.beogym.gaussians import load_ply
from navlab.envs.beogym.render import render_reference

CONF = Path(__file__).resolve().parent.parent / "conf" / "env" / "beogym.yaml"
SIZE = 16  # tiny frames keep the reference renderer quick


@pytest.fixture(scope="module")
def scene_root(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("beogym") / "session", sectors=3)


def _env(scene_root, **kw) -> BeoGymEnv:
    kw = {"fpv_size": SIZE, "backend": "reference", **kw}
    return BeoGymEnv(scene=scene_root, **kw)


def _in_sector(k: int, xy_world: tuple[float, float]) -> np.ndarray:
    """A world point on the ground in sector k's frame (from the node's pose, not the edges)."""
    x, y = xy_world
    T = relative_transform(sector_pose(k), np.eye(4))
    return T[:3, :3] @ np.array([x, y, SLOPE * x]) + T[:3, 3]


def _world(pose) -> tuple[np.ndarray, np.ndarray]:
    """A body pose's position and forward axis in the world frame."""
    T = sector_pose(pose.sector) @ pose.matrix()
    return T[:3, 3], T[:3, 0]


@pytest.mark.parametrize("actions", ["discrete", "continuous"])
def test_gymnasium_env_checker_passes_without_warnings(scene_root, actions):
    env = gymnasium.make(
        "navlab/BeoGym-v0",
        scene=str(scene_root),
        actions=actions,
        fpv_size=SIZE,
        backend="reference",
        render_mode="rgb_array",
        disable_env_checker=True,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_same_seed_and_actions_give_the_same_episode(scene_root):
    def play(seed: int) -> list:
        env = _env(scene_root, actions="continuous")
        obs, info = env.reset(seed=seed)
        out = [(obs, 0.0, info, env.pose.xyz.copy())]
        actions = np.random.default_rng(5).uniform(-1, 1, (25, 2)).astype(np.float32)
        for a in actions:
            obs, reward, term, trunc, info = env.step(a)
            out.append((obs, reward, info, env.pose.xyz.copy()))
            if term or trunc:
                break
        env.close()
        return out

    first, again, other = play(3), play(3), play(4)
    assert len(first) == len(again)
    for (o1, r1, i1, p1), (o2, r2, i2, p2) in zip(first, again, strict=True):
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)
        assert r1 == r2 and i1 == i2 and np.array_equal(p1, p2)
    assert not np.array_equal(first[0][3], other[0][3])


def test_a_reset_starts_on_a_free_cell_with_a_goal_in_range(scene_root):
    env = _env(scene_root, goal_distance_m=(4.0, 9.0))
    sectors = set()
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        pose = env.pose
        sectors.add(pose.sector)
        maps = env.scene.maps(pose.sector)
        rows, cols, _ = maps.cell_of(pose.xyz[None, :2])
        assert maps.occupancy[rows[0], cols[0]] == 0  # FREE
        assert 4.0 <= info["distance_to_goal_m"] <= 9.0
        assert info["goal_sector"] in (pose.sector, *env.scene.neighbours(pose.sector))
        world, _ = _world(pose)
        # on the ground (to the bilinear blend's flattening by a map's edge: under 2 cm)
        assert world[2] == pytest.approx(SLOPE * world[0], abs=0.02)
        # the goal vector: the goal in the robot's frame over D = 2 x 9 m
        goal = env.goal_here() - pose.xyz
        yaw = pose.rpy[2]
        ahead = math.cos(yaw) * goal[0] + math.sin(yaw) * goal[1]
        assert obs["goal"][0] == pytest.approx(ahead / 18.0, abs=1e-6)
    assert sectors == {0, 1, 2}  # Algorithm 2 line 1: a random node


def test_a_drive_across_sector_boundaries_switches_and_renders_the_new_sector(scene_root):
    env = _env(scene_root, render_mode="rgb_array")
    x0, y0, _ = _in_sector(0, (5.0, 0.0))
    gx, gy, _ = _in_sector(2, (20.5, 0.0))
    obs, info = env.reset(seed=0, options={"start": [0, x0, y0, 0.0], "goal": [2, gx, gy]})
    assert env.scene.cached() == [0, 1, 2]  # the start's, its neighbour (prefetched), the goal's
    d0, total = info["distance_to_goal_m"], 0.0
    track = [_world(env.pose)]
    switched_at = []
    for i in range(200):
        before = env.pose
        obs, reward, term, trunc, info = env.step(1)  # forward at 2 m/s
        total += reward
        pose = env.pose
        track.append(_world(pose))
        if info["switched"]:
            switched_at.append(i)
            assert pose.sector == before.sector + 1
            assert env.scene.cached() == sorted(
                {pose.sector - 1, pose.sector, pose.sector + 1} & {0, 1, 2}
            )
            # rendered from the new sector's own splat and frame: the file's Gaussians at the
            # camera pose in that frame, unlike the old sector's splat at that pose
            viewmat = env.motion.viewmat(pose)
            ply = env.scene.root / f"sectors/{pose.sector:04d}/splat.ply"
            old = env.scene.root / f"sectors/{before.sector:04d}/splat.ply"
            image = render_reference(load_ply(ply), viewmat, env.K, SIZE, SIZE)
            wrong = render_reference(load_ply(old), viewmat, env.K, SIZE, SIZE)
            expected = np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)
            assert np.array_equal(obs["pixels"], expected)
            assert np.abs(obs["pixels"].astype(int) - np.round(wrong.clip(0, 1) * 255)).mean() > 5
            assert np.array_equal(env.render(), obs["pixels"])
        if term or trunc:
            break
    assert term and info["success"] == 1 and info["collided"] == 0
    assert len(switched_at) == 2 and info["sector_switches"] == 2 and pose.sector == 2
    positions = np.array([p for p, _ in track])
    forwards = np.array([f for _, f in track])
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps.max() <= 2.0 * 4 / 50 * 1.01  # at most 4 control steps at 2 m/s: no jump
    # Straight along the corridor and on the ground, to the flattening of the bilinear blend
    # near a map's edge (where a switch happens): a few mm.
    assert np.allclose(positions[:, 1], 0.0, atol=2e-3)
    assert np.allclose(positions[:, 2], SLOPE * positions[:, 0], atol=0.015)
    climb = np.array([1.0, 0.0, SLOPE]) / math.hypot(1.0, SLOPE)
    assert np.allclose(forwards, climb, atol=1e-4)  # pitched up the slope in every sector
    assert total == pytest.approx((d0 - info["distance_to_goal_m"]) / d0 + 1.0)


def test_driving_into_the_box_ends_the_episode_at_the_last_free_pose(scene_root):
    env = _env(scene_root)
    x, y, _ = _in_sector(0, (1.0, 1.75))  # the box spans x 3..4, y 1..2.5
    env.reset(seed=0, options={"start": [0, x, y, 0.0]})
    for _ in range(100):
        _, reward, term, trunc, info = env.step(1)
        if term or trunc:
            break
    assert term and not trunc and info["collided"] == 1 and info["success"] == 0
    radius = env.motion.robot.radius_m
    world, _ = _world(env.pose)
    assert 3.0 - radius - 4 * 2.0 / 50 <= world[0] <= 3.0 - radius


def test_truncated_after_max_steps_and_stopping_pays_nothing(scene_root):
    env = _env(scene_root, max_steps=4)
    _, start = env.reset(seed=2)
    xyz = env.pose.xyz.copy()
    for i in range(4):
        _, reward, term, trunc, info = env.step(0)  # stop
        assert reward == 0.0 and not term and trunc == (i == 3)
    assert np.array_equal(env.pose.xyz, xyz) and info == start


def test_fpv_size_takes_a_width_and_height(scene_root):
    env = _env(scene_root, fpv_size=[24, 12], render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs["pixels"].shape == (12, 24, 3) == env.observation_space["pixels"].shape
    assert env.K[0, 2] == 12.0 and env.K[1, 2] == 6.0 and env.K[0, 0] == pytest.approx(12.0)
    assert obs["pixels"].any()  # the ground is in view
    assert _env(scene_root).render() is None


def test_bad_arguments_options_and_actions_raise(scene_root, tmp_path):
    bad = [
        ({"actions": "joystick"}, "actions"),
        ({"backend": "nope"}, "backend"),
        ({"fpv_size": 0}, "fpv_size"),
        ({"fpv_size": [84]}, "fpv_size"),
        ({"max_steps": 0}, "max_steps"),
        ({"goal_distance_m": (5.0, 2.0)}, "goal_distance_m"),
        ({"goal_radius_m": 0.0}, "goal_radius_m"),
        ({"render_mode": "human"}, "render_mode"),
        ({"hfov_deg": 0.0}, "hfov_deg"),
        ({"scene": tmp_path}, "sequence graph"),
    ]
    for kw, word in bad:
        with pytest.raises(ValueError, match=word):
            _env(kw.pop("scene", scene_root), **kw)
    env = _env(scene_root)
    with pytest.raises(RuntimeError, match="reset"):
        env.pose  # noqa: B018 - the property raises before a reset
    env.reset(seed=0)
    with pytest.raises(ValueError, match="integer in"):
        env.step(6)
    with pytest.raises(ValueError, match="unknown keys"):
        env.reset(options={"begin": 1})
    x, y, _ = _in_sector(0, (3.5, 1.75))  # inside the box
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": [0, x, y, 0.0]})
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": [0, 100.0, 0.0]})
    env = _env(scene_root, goal_distance_m=(90.0, 95.0))
    with pytest.raises(ValueError, match="goal_distance_m"):
        env.reset(seed=0)


def test_the_env_config_builds_the_env(scene_root):
    cfg = OmegaConf.load(CONF)
    assert gymnasium.spec(cfg.game).entry_point == "navlab.envs.beogym.env:BeoGymEnv"
    kwargs = OmegaConf.to_container(cfg.kwargs)
    assert kwargs["fpv_size"] == 84 and kwargs["backend"] == "cpu"
    kwargs.update(scene=str(scene_root), fpv_size=SIZE, backend="reference")
    env = BeoGymEnv(**kwargs)
    obs, _ = env.reset(seed=0)
    assert set(cfg.extra_keys) <= set(obs)
    assert cfg.channels == 3 * cfg.frame_stack == obs["pixels"].shape[-1]


def test_make_env_wraps_it_for_torchrl(scene_root, one_torch_thread):
    from navlab.rl import make_env

    kw = {"scene": str(scene_root), "fpv_size": SIZE, "backend": "reference"}
    env = make_env("navlab/BeoGym-v0", num_envs=2, seed=0, **kw)
    spec = env.observation_spec
    assert spec["pixels"].shape == (2, 3, SIZE, SIZE) and spec["goal"].shape == (2, 3)
    env.set_seed(0)
    td = env.rollout(3, break_when_any_done=False)
    assert td["pixels"].shape == (2, 3, 3, SIZE, SIZE)
    # set_seed resets copy i with seed + i; the rollout's reset is that copy's next one
    ref = _env(scene_root)
    ref.reset(seed=0)
    obs, _ = ref.reset()
    assert np.array_equal(td["pixels"][0, 0].numpy(), obs["pixels"].transpose(2, 0, 1))
    env.close()


def test_navlab_rl_trains_frozen_encoder_ppo_in_beogym(scene_root, tmp_path):
    torch.manual_seed(0)
    artifact = tmp_path / "encoder.pt"
    config = {"_target_": "navlab.encoders.NatureCNN", "in_channels": 3, "embedding_dim": 32}
    save_encoder(artifact, NatureCNN(in_channels=3, embedding_dim=32), config)
    run_dir = tmp_path / "rl"
    out = run_cli(
        "navlab-rl",
        "env=beogym",
        f"env.kwargs.scene={scene_root}",
        f"encoder.artifact={artifact}",
        f"hydra.run.dir={run_dir}",
        "env.num_envs=2",
        "ppo.total_frames=64",
        "ppo.frames_per_batch=32",
        "ppo.minibatch_size=16",
        "ppo.epochs=1",
        "ppo.eval_every=0",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "trained 64 frames" in out.stdout
    assert (run_dir / "checkpoints" / "last.pt").is_file()
    # a scene without splats is one clear error naming the builder
    bare = tmp_path / "bare"
    write_scene(bare, sectors=2)
    graph = bare / "sequence_graph.json"
    graph.write_text(graph.read_text().replace('"splat"', '"no_splat"'))
    out = run_cli(
        "navlab-rl",
        "env=beogym",
        f"env.kwargs.scene={bare}",
        f"encoder.artifact={artifact}",
        f"hydra.run.dir={tmp_path / 'rl2'}",
    )
    assert out.returncode == 2 and "data=beogym_sectors" in out.stderr
