"""TorchRL: the native batched env and the PettingZoo env through torchrl's wrapper."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import flockzoo
from flockzoo.envs.torchrl import FlockingEnv


@pytest.mark.parametrize("scenario", ["open", "obstacles"])
def test_batched_env_passes_check_env_specs(scenario):
    check_env_specs(FlockingEnv(num_envs=3, n_agents=9, scenario=scenario, seed=0))


def test_batched_env_keys_and_shapes():
    env = FlockingEnv(num_envs=4, n_agents=9, max_cycles=20, seed=0)
    td = env.rollout(5)
    assert td["robot", "observation"].shape == (4, 5, 9, 40)
    assert td["next", "robot", "reward"].shape == (4, 5, 9, 1)
    assert td["state"].shape == (4, 5, 3, 3, 3)
    assert td["next", "done"].shape == (4, 5, 1)
    assert td["next", "info", "alignment"].shape == (4, 5)


def test_partial_resets_restart_only_finished_worlds():
    env = FlockingEnv(num_envs=3, n_agents=9, max_cycles=7, seed=1)
    td = env.rollout(25, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    # every world truncates at steps 7, 14, 21: each episode end was followed by a reset
    assert done.sum().item() == 3 * 3
    assert done[:, [6, 13, 20]].all()
    times = td["next", "info", "time"]
    torch.testing.assert_close(times[:, 7], torch.full((3,), 0.1))


def test_batched_env_is_deterministic_under_a_seed():
    a = FlockingEnv(num_envs=2, n_agents=9, seed=3).rollout(10)
    b = FlockingEnv(num_envs=2, n_agents=9, seed=3).rollout(10, auto_reset=True)
    torch.testing.assert_close(a["robot", "observation"][:, 0], b["robot", "observation"][:, 0])


def test_bad_option_raises():
    with pytest.raises(TypeError, match="lidar_beamz"):
        FlockingEnv(num_envs=1, lidar_beamz=3)


def test_pettingzoo_wrapper_resets_across_episode_ends():
    base = flockzoo.parallel_env(n_agents=9, max_cycles=6)
    env = PettingZooWrapper(base, return_state=True, use_mask=True, seed=0)
    td = env.rollout(20, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert done.sum().item() == 3  # ends at steps 6, 12, 18, each followed by a reset
    assert done[[5, 11, 17]].all()
    assert td["state"].shape == (20, 3, 3, 3)
    group = next(iter(env.group_map))
    assert td[group, "observation"].shape == (20, 9, 40)
    check_env_specs(env)


def test_pettingzoo_wrapper_keeps_the_flock_metrics():
    """Reset infos carry the metrics, so the wrapper builds info specs and fills them."""
    base = flockzoo.parallel_env(n_agents=9, max_cycles=6)
    env = PettingZooWrapper(base, return_state=True, use_mask=True, seed=0)
    td = env.rollout(8, break_when_any_done=False)
    group = next(iter(env.group_map))
    time = td["next", group, "info", "time"]  # (steps, robots)
    assert time.shape == (8, 9)
    assert torch.allclose(time[:6, 0].double(), 0.1 * torch.arange(1, 7, dtype=torch.float64))
    assert torch.isfinite(td["next", group, "info", "alignment"]).all()
