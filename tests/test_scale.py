"""A thousand robots in one world, and 400 in each of 16: the physics invariants hold.

Large worlds run code paths small ones never reach (the dynamics' and the LiDAR's grids, the
x-order sweep of the minimum distance, the goal disc grown to hold the flock), so these tests
step them for a few steps and check what every step must keep: no two bodies overlap, nobody
leaves the free space, every LiDAR reading lies in its range, every observation is finite and
inside the observation space, and the k x k state grid holds every robot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch

import flockzoo
from flockzoo.batched import BatchedFlock
from flockzoo.scenarios.goal import goal_capacity, packed_area
from flockzoo.task import grid_size, robots_needed

STEPS = 5
OVERLAP_TOLERANCE = 1e-6
"""[m] How far two body discs (or a body and a wall) may interpenetrate: float32 rounding."""


def check_invariants(env: BatchedFlock) -> None:
    """The invariants of the module docstring on `env`'s current state."""
    config = env.config
    r = config.robot_radius
    pos = env.world.pos.to(torch.float64).numpy()  # (B, n, 2)
    for world in pos:
        d = np.inf
        order = np.argsort(world[:, 0])
        for a, i in enumerate(order[:-1]):  # plain sweep, independent of flockzoo.metrics
            gaps = world[order[a + 1 :]] - world[i]
            near = gaps[np.abs(gaps[:, 0]) < 2 * r]
            if len(near):
                d = min(d, float(np.sqrt((near**2).sum(1)).min()))
        assert d >= 2 * r - OVERLAP_TOLERANCE, f"two robots overlap: centres {d:.6f} m apart"
    room = env.scenario.free_space.buffer(-(r - OVERLAP_TOLERANCE))
    inside = shapely.contains_xy(room, pos[..., 0].ravel(), pos[..., 1].ravel())
    assert inside.all(), f"{int((~inside).sum())} robots outside the free space"
    lidar = env.world.lidar().numpy()
    assert lidar.shape == (env.num_envs, env.n_agents, config.lidar_beams)
    assert (lidar >= config.lidar_range_min).all() and (lidar <= config.lidar_range_max).all()
    state = env.state().numpy()
    k = grid_size(env.n_agents)
    assert state.shape == (env.num_envs, k, k, 3) and np.isfinite(state).all()
    robots = state.reshape(env.num_envs, k * k, 3)[:, : env.n_agents]
    assert ((robots[..., :2] >= 0) & (robots[..., :2] <= 1)).all()


@pytest.mark.parametrize(("n", "worlds"), [(1000, 1), (400, 16)])
def test_large_worlds_keep_the_invariants(n: int, worlds: int) -> None:
    env = BatchedFlock(num_envs=worlds, n_agents=n, scenario="open", seed=0)
    obs = env.reset()
    low, high = (torch.as_tensor(b) for b in env.layout.bounds(env.config))
    check_invariants(env)
    gen = torch.Generator().manual_seed(0)
    for _ in range(STEPS):
        step = env.step(torch.rand(worlds, n, 2, generator=gen) * 2 - 1)
        obs = step.obs
        assert obs.shape == (worlds, n, env.obs_dim) and torch.isfinite(obs).all()
        assert ((obs >= low - 1e-6) & (obs <= high + 1e-6)).all()
        assert torch.isfinite(step.reward).all()
        check_invariants(env)


def test_a_thousand_robots_through_the_pettingzoo_env() -> None:
    env = flockzoo.parallel_env(n_agents=1000, scenario="open")
    observations, _ = env.reset(seed=1)
    assert len(observations) == 1000
    rng = np.random.default_rng(1)
    for _ in range(STEPS):
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        observations, rewards, _, _, _ = env.step(actions)
        assert all(np.isfinite(o).all() for o in observations.values())
        assert all(env.observation_space(a).contains(o) for a, o in observations.items())
        assert all(math.isfinite(x) for x in rewards.values())
    check_invariants(env.core)


def test_the_goal_of_open_holds_a_thousand_robots() -> None:
    """flock_v1's success needs 90 % of 1,000 robots inside the goal region at once: the disc
    `open` is given must hold them at the flock's spacing, inside the arena."""
    env = BatchedFlock(num_envs=1, n_agents=1000, scenario="open", seed=0)
    config = env.config
    scenario = env.scenario
    needed = robots_needed(1000, config.success_fraction)
    spacing = max(config.neighbour_spacing, 2 * config.robot_radius)
    assert goal_capacity(scenario, config.robot_radius) >= packed_area(needed, spacing)
