"""Reward formula, state grid and config validation."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flockzoo.config import FlockConfig
from flockzoo.task import (
    EMPTY_CELL,
    ObservationLayout,
    goal_bonus,
    grid_size,
    reward,
    speed_along_path,
    state_grid,
)

CFG = FlockConfig.defaults(0)  # flock_v0's reward (flock_v1's: tests/test_reward_v1.py)


def still(shape):
    """No speed along the path for a (B, n) population."""
    return torch.zeros(shape)


def test_reward_formula_team():
    aligned = torch.tensor([[1.0, 0.0, 0.5, 0.5]])  # A = 0.5, e = 0.5
    action = torch.tensor([[[0.6, 0.8]] * 4])  # |a| = 1
    speed = torch.tensor([[1.0, 0.0, 0.5, 0.5]])  # mean 0.5
    expected = (
        CFG.reward_r0
        + CFG.reward_alpha / (0.5 + CFG.reward_eps)
        + CFG.reward_beta * 1.0
        + CFG.reward_speed * 0.5
    )
    torch.testing.assert_close(reward(aligned, action, speed, CFG), torch.full((1, 4), expected))


def test_aligned_still_flock_is_capped_below_a_moving_one():
    """SPEC 5: facing the path earns at most R_max - w_v; only moving along it reaches R_max."""
    aligned = torch.ones((2, 9))
    r_still = reward(aligned, torch.zeros((2, 9, 2)), still((2, 9)), CFG)
    r_moving = reward(aligned, torch.zeros((2, 9, 2)), torch.ones((2, 9)), CFG)
    assert torch.all(r_still == CFG.reward_max - CFG.reward_speed)
    assert torch.all(r_moving == CFG.reward_max)
    assert CFG.reward_speed >= 0.1 * (CFG.reward_max - CFG.reward_r0)


def test_speed_along_path_is_the_velocity_made_good():
    v = torch.tensor([[0.22, 0.11, 0.22, 0.0]])
    a = torch.tensor([[1.0, 1.0, -1.0, 1.0]])
    torch.testing.assert_close(speed_along_path(v, a, 0.22), torch.tensor([[1.0, 0.5, -1.0, 0.0]]))


def test_per_agent_reward_differs_per_robot():
    cfg = FlockConfig.defaults(0).__class__.from_options({"per_agent_reward": True}, CFG)
    speed = torch.tensor([[0.0, 0.5]])
    r = reward(torch.tensor([[0.9, -0.5]]), torch.zeros((1, 2, 2)), speed, cfg)
    assert r[0, 0] > r[0, 1]
    expected = cfg.reward_r0 + cfg.reward_alpha / (1.5 + cfg.reward_eps) + cfg.reward_speed * 0.5
    assert r[0, 1] == pytest.approx(expected)


def test_goal_bonus_pays_the_cap_for_every_step_saved():
    at_goal = torch.tensor([True, False, True])
    steps = torch.tensor([400, 400, CFG.max_cycles])
    bonus = goal_bonus(at_goal, steps, CFG)
    assert bonus.tolist() == [CFG.reward_max * (CFG.max_cycles - 400), 0.0, 0.0]
    off = goal_bonus(at_goal, steps, FlockConfig.from_options({"reward_goal": 0.0}, CFG))
    assert off.tolist() == [0.0, 0.0, 0.0]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=1, max_size=20), st.floats(-1, 1))
def test_reward_grows_as_alignment_error_shrinks(values, shift):
    a = torch.tensor([values], dtype=torch.float64)
    better = (a + abs(shift) * (1 - a)).clamp(max=1.0)  # every robot at least as aligned
    act = torch.zeros((1, len(values), 2), dtype=torch.float64)
    s = torch.zeros((1, len(values)), dtype=torch.float64)
    assert (reward(better, act, s, CFG) >= reward(a, act, s, CFG) - 1e-9).all()
    assert (reward(a, act, s, CFG) <= CFG.reward_max - CFG.reward_speed).all()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"reward_speed": -1.0}, "reward_speed must be a float in [0, 1e+06], got -1.0"),
        ({"reward_speed": math.inf}, "reward_speed must be a float in [0, 1e+06], got inf"),
        ({"reward_speed": 100.0}, "reward_speed (100.0) must be below reward_max - reward_r0"),
        ({"reward_goal": -0.5}, "reward_goal must be a float in [0, 1e+06], got -0.5"),
        ({"reward_goal": math.nan}, "reward_goal must be a float in [0, 1e+06], got nan"),
    ],
)
def test_reward_fields_are_validated(options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        FlockConfig(**options)


@pytest.mark.parametrize(("n", "k"), [(1, 1), (4, 2), (9, 3), (10, 4), (100, 10)])
def test_grid_size(n, k):
    assert grid_size(n) == k


def test_state_grid_layout_and_padding():
    pos = torch.tensor([[[0.0, 0.0], [10.0, 5.0], [5.0, 2.5]]])
    theta = torch.tensor([[0.0, math.pi / 2, -math.pi]])
    grid = state_grid(pos, theta, (0.0, 0.0, 10.0, 5.0), occupancy=True)
    assert grid.shape == (1, 2, 2, 4)
    torch.testing.assert_close(grid[0, 0, 1], torch.tensor([1.0, 1.0, 0.5, 1.0]))  # robot 1
    torch.testing.assert_close(grid[0, 1, 0], torch.tensor([0.5, 0.5, -1.0, 1.0]))  # robot 2
    torch.testing.assert_close(grid[0, 1, 1], torch.tensor([EMPTY_CELL] * 3 + [0.0]))


def test_observation_layout_slices_tile_the_vector():
    layout = ObservationLayout(36)
    slices = [
        layout.lidar,
        layout.speed,
        layout.turn_rate,
        layout.heading_error_sin,
        layout.heading_error_cos,
    ]
    covered = [i for s in slices for i in range(s.start, s.stop)]
    assert covered == list(range(layout.size)) == list(range(40))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"robot_radius": -1.0},
        {"dt": float("nan")},
        {"lidar_beams": 0},
        {"lidar_range_min": 5.0},
        {"max_linear_speed": 2.0},  # one step longer than a body radius
        {"lidar_dropout": 1.0},
        {"reward_max": 50.0},
        {"cruise_speed": 1.0},
    ],
)
def test_bad_config_raises(kwargs):
    with pytest.raises(ValueError, match="FlockConfig"):
        FlockConfig(**kwargs)


def test_unknown_config_option_lists_valid_ones():
    with pytest.raises(TypeError, match="robot_radius"):
        FlockConfig.from_options({"robot_radius_m": 0.1})


def test_lidar_observations_stay_inside_the_observation_space_for_any_range_max():
    from gymnasium import spaces

    import flockzoo
    from flockzoo.config import FlockConfig
    from flockzoo.task import ObservationLayout, observe

    generator = torch.Generator().manual_seed(0)
    checked = 0
    for range_max in np.round(np.linspace(1.0, 10.0, 300), 4):
        config = FlockConfig(lidar_range_max=float(range_max))
        layout = ObservationLayout.from_config(config)
        space = spaces.Box(*layout.bounds(config), dtype=np.float32)
        zero = torch.zeros(2, 3)
        lidar = torch.rand(2, 3, layout.beams, generator=generator) * float(range_max)
        lidar[0] = 0.0  # every beam below lidar_range_min: a robot touching something
        ahead = zero if config.path_lookahead > 0 else None
        obs = observe(lidar, zero, zero, zero, config, ahead).numpy()
        for row in obs.reshape(-1, layout.size):
            assert space.contains(row), range_max
        checked += 1
    assert checked == 300
    env = flockzoo.parallel_env(n_agents=2, lidar_range_max=1.0226)  # one that rounded below
    config = FlockConfig(lidar_range_max=1.0226)
    low, _ = ObservationLayout.from_config(config).bounds(config)
    np.testing.assert_array_equal(env.observation_space("robot_0").low, low)
