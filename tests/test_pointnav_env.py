"""navlab/PointNav-v0: Gymnasium's checks, the action mapping, 50 Hz control under 15 Hz frames,
waypoint rewards with the expert, collisions, the goal vector, and the TorchRL wrapping."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from omegaconf import OmegaConf

import navlab.envs  # noqa: F401 - registers navlab/PointNav-v0
from navlab.envs.pointnav.env import (
    DISCRETE_ACTIONS,
    PointNavEnv,
    action_to_velocity,
    velocity_to_action,
)
from navlab.envs.pointnav.render import render_bev, render_fpv
from navlab.envs.pointnav.robot import DiffDrive, follow
from navlab.rl import make_env

CONF = Path(__file__).resolve().parent.parent / "conf" / "env" / "pointnav.yaml"
SEEDS = [0, 1]  # two towns keep the tests' town builds short
DIAGONAL = math.hypot(160.0, 160.0)  # the default town: 8 x 8 tiles of 20 m


def _env(**kw) -> PointNavEnv:
    return PointNavEnv(town_seeds=kw.pop("town_seeds", SEEDS), **kw)


def _goal_by_hand(pose: np.ndarray, target: np.ndarray, reach: float) -> np.ndarray:
    """(dx / D, dy / D, heading / pi) clipped to +-1: the target in the robot's frame."""
    gx, gy = target - pose[:2]
    yaw = pose[2]
    dx = math.cos(yaw) * gx + math.sin(yaw) * gy
    dy = -math.sin(yaw) * gx + math.cos(yaw) * gy
    return np.clip([dx / reach, dy / reach, math.atan2(dy, dx) / math.pi], -1.0, 1.0)


@pytest.mark.parametrize(("actions", "render_bev"), [("discrete", False), ("continuous", True)])
def test_gymnasium_env_checker_passes_without_warnings(actions, render_bev):
    env = gymnasium.make(
        "navlab/PointNav-v0",
        actions=actions,
        town_seeds=SEEDS,
        render_mode="rgb_array",
        render_bev=render_bev,
        disable_env_checker=True,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_the_action_table_and_its_inverse():
    robot = DiffDrive()  # 2 m/s, 2 rad/s
    table = {name: action_to_velocity(robot, t, s) for name, t, s in DISCRETE_ACTIONS}
    assert table == {
        "stop": (0.0, 0.0),
        "forward": (2.0, 0.0),
        "forward_left": (1.0, 1.0),
        "forward_right": (1.0, -1.0),
        "turn_left": (0.0, 2.0),
        "turn_right": (0.0, -2.0),
    }
    assert action_to_velocity(robot, 0.5, -0.25) == (1.5, -0.5)
    assert action_to_velocity(robot, 3.0, -7.0) == (2.0, -2.0)  # clipped to [-1, 1] first
    for v, omega in [(0.0, 0.0), (1.5, -0.5), (2.0, 2.0), (0.3, 1.1)]:
        action = velocity_to_action(robot, v, omega)
        assert action.dtype == np.float32
        assert np.allclose(action_to_velocity(robot, *action), (v, omega), atol=1e-6)
    assert np.array_equal(velocity_to_action(robot, -1.0, 5.0), [-1.0, 1.0])  # no reverse


def test_same_seed_and_actions_give_the_same_episode():
    def play(seed: int) -> list:
        env = _env(actions="continuous")
        obs, info = env.reset(seed=seed)
        out = [(obs, 0.0, info)]
        actions = np.random.default_rng(5).uniform(-1, 1, (30, 2)).astype(np.float32)
        for a in actions:
            obs, reward, term, trunc, info = env.step(a)
            out.append((obs, reward, info))
            if term or trunc:
                break
        return out

    first, again, other = play(3), play(3), play(4)
    assert len(first) == len(again)
    for (o1, r1, i1), (o2, r2, i2) in zip(first, again, strict=True):
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)
        assert r1 == r2 and i1 == i2
    assert not np.array_equal(first[0][0]["goal"], other[0][0]["goal"])


def test_a_step_holds_the_action_for_the_control_steps_until_the_next_frame():
    env = _env(actions="continuous")
    obs, _ = env.reset(seed=0)
    assert np.array_equal(obs["control"], [0.0, 0.0])
    robot = env.robot
    # 50 Hz control, 15 Hz camera: frames at control steps 0, 4, 7, 10, 14, 17, 20.
    for k in [4, 3, 3, 4, 3, 3]:
        before = env.pose
        obs, reward, term, trunc, _ = env.step(np.array([0.5, 0.25], np.float32))
        assert not (term or trunc)
        # constant (1.5 m/s, 0.5 rad/s) for k periods: one exact arc of k / 50 s
        assert np.allclose(env.pose, robot.step(before, 1.5, 0.5, dt=k / 50), atol=1e-9)
        assert np.allclose(obs["control"], [1.5, 0.5])
    env = _env(actions="discrete")
    env.reset(seed=1)
    before = env.pose
    env.step(1)  # forward, 2 m/s, for 4 periods: 0.16 m straight ahead
    ahead = before[:2] + 0.16 * np.array([math.cos(before[2]), math.sin(before[2])])
    assert np.allclose(env.pose, [*ahead, before[2]], atol=1e-9)


@pytest.mark.parametrize("goal_target", ["route_end", "next_waypoint"])
def test_the_goal_vector_is_the_target_in_the_robot_frame(goal_target):
    env = _env(actions="discrete", goal_target=goal_target)
    obs, info = env.reset(seed=2)
    for action in [None, 1, 1, 4, 1, 2]:
        if action is not None:
            obs, _, _, _, info = env.step(action)
        points = env.route_waypoints
        if goal_target == "route_end":
            target, reach = points[-1], DIAGONAL
        else:  # D = 4 waypoint spacings (4 m each in _env)
            target, reach = points[info["waypoints_reached"] + 1], 16.0
        assert obs["goal"].dtype == np.float32
        assert np.allclose(obs["goal"], _goal_by_hand(env.pose, target, reach), atol=1e-6)
    assert np.array_equal(env.goal_xy, points[-1])
    assert info["distance_to_goal_m"] == pytest.approx(np.hypot(*(points[-1] - env.pose[:2])))


def _drive_expert(env: PointNavEnv, seed: int) -> tuple[list[float], dict, bool, bool, int]:
    _, info = env.reset(seed=seed)
    start_reached = info["waypoints_reached"]
    rewards = []
    while True:
        v, omega = follow(env.robot, env.pose, env.route_waypoints)
        obs, reward, term, trunc, info = env.step(velocity_to_action(env.robot, v, omega))
        assert np.allclose(obs["control"], [v, omega], atol=1e-6)
        rewards.append(reward)
        if term or trunc:
            return rewards, info, term, trunc, start_reached


@pytest.mark.parametrize("seed", [0, 2])
def test_the_expert_reaches_the_goal_for_a_reward_of_one(seed):
    env = _env(actions="continuous")
    rewards, info, term, trunc, start_reached = _drive_expert(env, seed)
    n = info["waypoints_total"]
    assert term and not trunc and start_reached == 0
    assert info["success"] == 1 and info["collided"] == 0 and info["waypoints_reached"] == n
    assert sum(rewards) == pytest.approx(1.0)
    # each reward pays a whole number of waypoints at 1 / N each
    units = np.array(rewards) * n
    assert np.allclose(units, np.round(units)) and (units >= 0).all() and round(units.sum()) == n
    assert info["distance_to_goal_m"] < env.waypoint_radius_m


def test_waypoints_reached_at_the_start_pay_nothing_and_the_route_still_pays_one():
    # 0.5 m apart and a 1.5 m radius: the first few are reached before the first step
    env = _env(actions="continuous", waypoint_spacing_m=0.5, waypoint_radius_m=1.5)
    rewards, info, term, _, start_reached = _drive_expert(env, 2)
    assert start_reached >= 2 and term and info["success"] == 1
    assert sum(rewards) == pytest.approx(1.0)


def test_driving_into_a_building_ends_the_episode_at_the_last_free_pose():
    env = _env(actions="continuous")
    env.reset(seed=0)
    boxes = env.town.boxes
    xy = env.pose[:2]
    gap = np.hypot(
        np.maximum(np.maximum(boxes[:, 0] - xy[0], xy[0] - boxes[:, 2]), 0),
        np.maximum(np.maximum(boxes[:, 1] - xy[1], xy[1] - boxes[:, 3]), 0),
    )
    box = boxes[np.argmin(gap)]
    target = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    total = 0.0
    for _ in range(400):
        pose = env.pose
        error = math.atan2(*(target - pose[:2])[::-1]) - pose[2]
        error = (error + math.pi) % (2 * math.pi) - math.pi
        # turn on the spot until facing the box centre, then drive straight at it
        throttle = 1.0 if abs(error) < 0.05 else -1.0
        _, reward, term, trunc, info = env.step(np.array([throttle, error / 0.3], np.float32))
        total += reward
        if term or trunc:
            break
    assert term and not trunc
    assert info["collided"] == 1 and info["success"] == 0
    robot = env.robot
    pose = env.pose
    assert not robot.collides(env.town, pose)
    # it stopped within one control step of the contact
    assert robot.collides(env.town, robot.step(pose, 2.0, 0.0))
    assert total < 1.0


def test_truncated_after_max_steps():
    env = _env(actions="discrete", max_steps=5)
    _, start = env.reset(seed=0)
    pose = env.pose
    for i in range(5):
        _, reward, term, trunc, info = env.step(0)  # stop
        assert reward == 0.0 and not term and trunc == (i == 4)
    assert np.array_equal(env.pose, pose) and info == start


def test_bev_and_render():
    env = _env(actions="discrete", render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    assert np.array_equal(env.bev(), render_bev(env.town, tuple(env.pose)))
    assert np.array_equal(env.bev(32, 16.0), render_bev(env.town, env.pose, size=32, metres=16.0))
    assert np.array_equal(env.render(), obs["pixels"])
    assert np.array_equal(obs["pixels"], render_fpv(env.town, tuple(env.pose)))
    env.render_bev = True
    image = env.render()
    assert image.shape == (84, 168, 3) and np.array_equal(image[:, :84], obs["pixels"])
    assert tuple(image[42, 84 + 42]) == (0, 200, 0)  # the robot, at the BEV's centre
    assert (image[:, 84:] == (255, 0, 0)).all(axis=-1).sum() == 1  # one goal cell
    assert _env(actions="discrete").render() is None


def test_bad_arguments_and_actions_raise():
    bad = [
        ({"actions": "joystick"}, "actions"),
        ({"goal_target": "nowhere"}, "goal_target"),
        ({"town_seeds": []}, "town_seeds"),
        ({"min_route_tiles": 1}, "min_route_tiles"),
        ({"min_route_tiles": 3, "max_route_tiles": 2}, "max_route_tiles"),
        ({"waypoint_radius_m": 19.8}, "waypoint_radius_m"),
        ({"waypoint_spacing_m": 0.0}, "waypoint_spacing_m"),
        ({"render_mode": "human"}, "render_mode"),
        ({"town": {"size": [1, 1]}}, "size"),
    ]
    for kw, word in bad:
        with pytest.raises(ValueError, match=word):
            _env(**kw)
    env = _env(actions="discrete")
    with pytest.raises(RuntimeError, match="reset"):
        env.pose  # noqa: B018 - the property raises before a reset
    env.reset(seed=0)
    with pytest.raises(ValueError, match="integer in"):
        env.step(6)
    env = _env(actions="continuous")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="throttle, steer"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="throttle, steer"):
        env.step(np.array([np.nan, 0.0], np.float32))


def test_make_env_wraps_it_for_torchrl(one_torch_thread):
    env = make_env("navlab/PointNav-v0", num_envs=2, seed=0, town_seeds=SEEDS)
    spec = env.observation_spec
    assert spec["pixels"].shape == (2, 3, 84, 84) and spec["pixels"].dtype == torch.uint8
    assert spec["goal"].shape == (2, 3) and spec["control"].shape == (2, 2)
    assert env.action_spec.n == len(DISCRETE_ACTIONS)
    env.set_seed(0)
    actions = iter(torch.tensor([[1, 4], [1, 1], [2, 0]]))
    td = env.rollout(3, lambda td: td.set("action", next(actions)), break_when_any_done=False)
    assert td["pixels"].shape == (2, 3, 3, 84, 84) and td["goal"].shape == (2, 3, 3)
    # set_seed resets copy i with seed + i; the rollout's reset is that copy's next one
    ref = _env(actions="discrete")
    ref.reset(seed=0)
    obs, _ = ref.reset()
    assert np.array_equal(td["pixels"][0, 0].numpy(), obs["pixels"].transpose(2, 0, 1))
    assert np.allclose(td["goal"][0, 0].numpy(), obs["goal"])
    env.close()
    env = make_env("navlab/PointNav-v0", num_envs=2, seed=0, town_seeds=SEEDS, actions="continuous")
    assert env.action_spec.shape == (2, 2)
    td = env.rollout(2, break_when_any_done=False)
    assert td["control"].shape == (2, 2, 2)
    env.close()


def test_the_env_config_builds_the_env():
    cfg = OmegaConf.load(CONF)
    assert gymnasium.spec(cfg.game).entry_point == "navlab.envs.pointnav.env:PointNavEnv"
    env = PointNavEnv(**OmegaConf.to_container(cfg.kwargs))
    obs, _ = env.reset(seed=0)
    assert set(cfg.extra_keys) <= set(obs)
    assert cfg.channels == 3 * cfg.frame_stack == obs["pixels"].shape[-1]
    assert env.town_seeds == list(range(8)) and env.town.size == (8, 8)


def test_traffic_shows_in_the_views_and_running_into_a_vehicle_is_a_collision():
    env = _env(actions="discrete", traffic_vehicles=30)
    plain = _env(actions="discrete")
    obs, _ = env.reset(seed=5)
    plain_obs, _ = plain.reset(seed=5)
    assert np.array_equal(env.pose, plain.pose)  # traffic draws after the episode's route
    cars = env._cars
    assert cars.shape == (30, 5)
    # the vehicles are drawn: the views differ from the same episode without them somewhere
    assert not np.array_equal(env.bev(), plain.bev()) or not np.array_equal(
        obs["pixels"], plain_obs["pixels"]
    )
    # a vehicle put in front of the robot blocks it: driving forward ends in a collision
    x, y, yaw = env.pose
    ahead = np.array([x + 1.0 * math.cos(yaw), y + 1.0 * math.sin(yaw)])
    env._cars = cars.copy()
    env._cars[0] = [ahead[0] - 0.5, ahead[1] - 0.5, ahead[0] + 0.5, ahead[1] + 0.5, 1.5]
    env._traffic.advance = lambda s, boxes, *args, **kwargs: (s, boxes)  # parked
    for _ in range(20):
        _, _, terminated, _, info = env.step(1)
        if terminated:
            break
    assert terminated and info["collided"] == 1 and info["success"] == 0
    again = _env(actions="discrete", traffic_vehicles=30)
    again.reset(seed=5)
    assert np.array_equal(again._cars, cars)
