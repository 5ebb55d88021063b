"""Planning over a BEV: the local goal, one planning step, action mapping, whole episodes."""

import math

import numpy as np
import pytest
import torch
from torch import nn

from navlab.envs.pointnav.env import PointNavEnv
from navlab.envs.pointnav.navigate import (
    PlannerSettings,
    ReconstructedBEV,
    ground_truth_bev,
    local_goal,
    navigate,
    plan_velocity,
    to_action,
)
from navlab.envs.pointnav.robot import DiffDrive

S = PlannerSettings(bev_size=32, bev_metres=16.0, inflate_m=0.0, lookahead_cells=4)
ROBOT = DiffDrive()


def test_local_goal_is_the_farthest_remaining_waypoint_within_the_horizon():
    route = np.array([[0.0, 0.0], [4.0, 0.0], [8.0, 0.0], [12.0, 0.0], [30.0, 0.0]])
    pose = np.array([1.0, 0.0, 0.0])
    assert np.array_equal(local_goal(pose, route, 0, horizon_m=9.0), [8.0, 0.0])
    assert np.array_equal(local_goal(pose, route, 2, horizon_m=9.0), [12.0, 0.0])  # 11 m > 9
    assert np.array_equal(local_goal(pose, route, 4, horizon_m=9.0), [30.0, 0.0])  # all reached


def test_free_grid_drives_straight_at_a_goal_ahead():
    v, omega, path = plan_velocity(np.zeros((32, 32), bool), (6.0, 0.0), S, ROBOT)
    assert path is not None
    # The robot stands on the corner of four cells; the carrot is the centre of the cell 4 up
    # from the start cell (16, 16): 1.75 m ahead, 0.25 m right.
    assert omega == pytest.approx(S.heading_gain * math.atan2(-0.25, 1.75))
    assert v == pytest.approx(S.speed * math.cos(omega / S.heading_gain))


def test_a_goal_behind_turns_in_place_and_a_goal_left_turns_left():
    v, omega, _ = plan_velocity(np.zeros((32, 32), bool), (-6.0, 0.1), S, ROBOT)
    assert v == 0.0 and omega == ROBOT.max_angular
    _, omega, _ = plan_velocity(np.zeros((32, 32), bool), (0.0, 6.0), S, ROBOT)
    assert omega > 0


def test_a_wall_ahead_is_planned_around():
    grid = np.zeros((32, 32), bool)
    grid[10, 8:20] = True  # a wall across the way, 3 m ahead, open on the right (high cols)
    *_, path = plan_velocity(grid, (7.0, 0.0), S, ROBOT)
    assert path[-1] == (2, 16)
    assert not any(grid[c] for c in path)
    assert any(c[1] >= 20 or c[1] < 8 for c in path if c[0] == 10)


def test_a_blocked_goal_is_replaced_by_the_nearest_reachable_cell():
    grid = np.zeros((32, 32), bool)
    grid[:8, :] = True  # everything beyond 4 m ahead is blocked
    *_, path = plan_velocity(grid, (7.0, 0.0), S, ROBOT)
    assert path[-1] == (8, 16)


def test_walled_in_the_robot_goes_nearest_the_goal_then_turns_in_place():
    grid = np.zeros((32, 32), bool)
    grid[14, 14:19] = grid[18, 14:19] = grid[14:19, 14] = grid[14:19, 18] = True
    *_, path = plan_velocity(grid, (7.0, 0.0), S, ROBOT)
    assert path == [(16, 16), (15, 16)]  # the enclosed cell nearest the goal
    grid[15, 15:18] = grid[17, 15:18] = grid[15:18, 15] = grid[15:18, 17] = True
    v, omega, path = plan_velocity(grid, (7.0, 0.0), S, ROBOT)
    assert path is None and v == 0.0 and omega > 0


def test_to_action_is_exact_for_continuous_and_nearest_for_discrete():
    cont, disc = PointNavEnv(actions="continuous"), PointNavEnv(actions="discrete")
    assert np.allclose(cont.velocity(to_action(cont, 1.5, -0.5)), (1.5, -0.5))
    assert disc.velocity(to_action(disc, 2.0, 0.0)) == (2.0, 0.0)  # forward
    assert disc.velocity(to_action(disc, 0.0, -1.8)) == (0.0, -2.0)  # turn right
    assert disc.velocity(to_action(disc, 1.1, 0.9)) == (1.0, 1.0)  # forward left


def test_the_planner_on_the_true_bev_reaches_the_goal():
    env = PointNavEnv(town_seeds=[0, 1], actions="continuous", max_route_tiles=2)
    result = navigate(env, ground_truth_bev, episodes=3, seed=0, progress=False)
    assert result["success_rate"] == 1.0 and result["collision_rate"] == 0.0
    assert result["mean_reward"] == pytest.approx(1.0)
    assert [r["seed"] for r in result["episodes"]] == [0, 1, 2]
    again = navigate(env, ground_truth_bev, episodes=3, seed=0, progress=False)
    assert [r["steps"] for r in again["episodes"]] == [r["steps"] for r in result["episodes"]]


class _Oracle(nn.Module):
    """A 'decoder' that returns +-10 logits of a fixed grid, whatever the embedding."""

    def __init__(self, grid: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("logits", torch.from_numpy(np.where(grid, 10.0, -10.0)).float())

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.logits.expand(z.shape[0], 1, *self.logits.shape)


def test_reconstructed_bev_thresholds_the_decoded_probabilities():
    grid = np.zeros((8, 8), bool)
    grid[2, 3] = True
    encoder = nn.Sequential(nn.Flatten(), nn.LazyLinear(4))
    bev = ReconstructedBEV(encoder, _Oracle(grid), threshold=0.5)
    obs = {"pixels": np.zeros((6, 6, 3), np.uint8)}
    assert np.array_equal(bev(obs, None, S), grid)
    with pytest.raises(ValueError, match=r"planner.bev_size: the BEV is \(8, 8\)"):
        plan_velocity(bev(obs, None, S), (1.0, 0.0), S, ROBOT)
    with pytest.raises(ValueError, match="planner.threshold"):
        ReconstructedBEV(encoder, _Oracle(grid), threshold=1.0)
