"""PettingZoo conformance of every registered scenario, plus bad-input handling (the versioned
module itself, ``max_cycles_test`` included: tests/envs/test_flock_v0.py)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from pettingzoo.test import (
    api_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
)

import flockzoo
import flockzoo.batched
from flockzoo import scenarios

N = 9
SCENARIOS = scenarios.names()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_api(scenario):
    parallel_api_test(flockzoo.parallel_env(N, scenario, max_cycles=150), num_cycles=200)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_seed(scenario):
    parallel_seed_test(
        functools.partial(flockzoo.parallel_env, N, scenario, max_cycles=60), num_cycles=60
    )


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_aec_api(scenario):
    api_test(flockzoo.env(N, scenario, max_cycles=40), num_cycles=40)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_render(scenario):
    render_test(
        functools.partial(flockzoo.env, N, scenario, max_cycles=20, render_mode="rgb_array")
    )


def test_rgb_array_frame():
    env = flockzoo.parallel_env(N, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_names_spaces_state_and_extras():
    env = flockzoo.parallel_env(N)
    obs, _ = env.reset(seed=3)
    assert env.possible_agents == [f"robot_{i}" for i in range(N)]
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert env.state().shape == env.state_space.shape == (3, 3, 3)
    assert env.state_space.contains(env.state())
    assert env.poses.shape == (N, 3) and env.poses.dtype == np.float64
    assert env.config.robot_radius == pytest.approx(0.105)
    assert env.config.lidar_beams == 36 and env.config.lidar_range_max == pytest.approx(3.5)
    assert env.scenario.arena.area > 0 and env.scenario.path.length > 0


def test_state_grid_shape_at_100_robots():
    env = flockzoo.parallel_env(100)
    env.reset(seed=0)
    assert env.state().shape == (10, 10, 3)


def test_unknown_option_raises():
    with pytest.raises(TypeError, match="lidar_beam"):
        flockzoo.parallel_env(N, lidar_beam=12)


def test_options_reach_the_config():
    env = flockzoo.parallel_env(N, lidar_beams=12, reward_beta=0.2)
    obs, _ = env.reset(seed=0)
    assert env.config.lidar_beams == 12 and env.config.reward_beta == 0.2
    assert obs["robot_0"].shape == (16,)


def zero_actions(env):
    return {a: np.zeros(2, dtype=np.float32) for a in env.agents}


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (np.array([np.nan, 0.0]), "robot_4.*not finite"),
        (np.array([np.inf, 0.0]), "robot_4.*not finite"),
        (np.zeros(3), r"robot_4.*shape \(2,\)"),
        ("fast", "robot_4.*not numeric"),
    ],
)
def test_bad_action_raises_and_env_stays_usable(bad, message):
    env = flockzoo.parallel_env(N)
    env.reset(seed=0)
    before = env.poses.copy()
    actions = zero_actions(env)
    actions["robot_4"] = bad
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    np.testing.assert_array_equal(env.poses, before)
    env.step(zero_actions(env))


def test_unknown_agent_and_missing_action_raise():
    env = flockzoo.parallel_env(N)
    env.reset(seed=0)
    actions = zero_actions(env)
    actions["robot_99"] = np.zeros(2)
    with pytest.raises(ValueError, match="unknown agent 'robot_99'"):
        env.step(actions)
    actions = zero_actions(env)
    del actions["robot_2"]
    with pytest.raises(ValueError, match=r"missing action.*robot_2"):
        env.step(actions)
    env.step(zero_actions(env))


def test_actions_for_finished_agents_are_ignored():
    env = flockzoo.parallel_env(N, max_cycles=2)
    env.reset(seed=0)
    env.step(zero_actions(env))
    _, _, _, trunc, _ = env.step(zero_actions(env))
    assert all(trunc.values()) and env.agents == []
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.possible_agents})


def test_determinism_under_seed():
    def rollout(seed):
        env = flockzoo.parallel_env(N, "obstacles", max_cycles=50)
        env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = []
        while env.agents:
            acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
            obs, rew, *_ = env.step(acts)
            out.append((env.poses.copy(), obs["robot_0"].copy(), rew["robot_0"]))
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    for (pa, oa, ra), (pb, ob, rb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
    assert not np.array_equal(a[-1][0], c[-1][0])


def test_infos_carry_flock_metrics():
    env = flockzoo.parallel_env(N)
    env.reset(seed=0)
    *_, infos = env.step(zero_actions(env))
    info = infos["robot_0"]
    for key in (
        "alignment",
        "polarization",
        "group_area",
        "cohesion",
        "min_distance",
        "robot_collisions",
        "wall_collisions",
        "progress",
        "distance_travelled",
    ):
        assert key in info and np.isfinite(info[key]), key
    assert -1 <= info["alignment"] <= 1 and 0 <= info["polarization"] <= 1


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"lidar_noise_std": 0.02, "lidar_dropout": 0.1, "action_frame": "world"},
        {"backend": "torch"},
        {"version": 0},
        {"version": 0, "lidar_noise_std": 0.02, "lidar_dropout": 0.1, "action_frame": "world"},
    ],
    ids=["default", "noise-world-frame", "torch", "v0", "v0-noise-world-frame"],
)
def test_parallel_env_matches_batched_core_bit_for_bit(options):
    """300 steps (two truncations, re-seeded resets) of the ParallelEnv and of BatchedFlock at
    B = 1 with the same seed and actions: every output identical, bit for bit."""
    module = flockzoo.flock_v0 if options.get("version") == 0 else flockzoo
    env = module.parallel_env(N, "obstacles", max_cycles=120, **options)
    core = flockzoo.batched.BatchedFlock(1, N, "obstacles", max_cycles=120, **options)
    agents = env.possible_agents
    rng = np.random.default_rng(3)
    seed = 11
    obs, infos = env.reset(seed=seed)
    core_obs = core.reset(seed=seed)[0].numpy()
    for i, a in enumerate(agents):
        np.testing.assert_array_equal(obs[a], core_obs[i])
    kept = []
    for step in range(300):
        # out-of-range values (clipped), and every few steps lists: the checked input path
        action = rng.uniform(-1.5, 1.5, (N, 2)).astype(np.float32)
        if step % 7 == 0:
            actions = {a: action[i].tolist() for i, a in enumerate(agents)}
        else:
            actions = {a: action[i] for i, a in enumerate(agents)}
        obs, rew, term, trunc, infos = env.step(actions)
        result = core.step(torch.from_numpy(action).unsqueeze(0))
        table = result.info_table[0].tolist()
        for i, a in enumerate(agents):
            np.testing.assert_array_equal(obs[a], result.obs[0, i].numpy())
            assert rew[a] == result.reward[0, i].item()
            assert term[a] is bool(result.terminated[0])
            assert trunc[a] is bool(result.truncated[0])
            assert infos[a] == dict(zip(core.info_keys, table, strict=True))
        kept.append((obs["robot_0"], obs["robot_0"].copy(), rew["robot_0"]))
        if not env.agents:
            seed += 1
            env.reset(seed=seed)
            core.reset(seed=seed)
    # what a step returned is the caller's: later steps neither overwrite it nor share dicts
    for returned, copy, _ in kept:
        np.testing.assert_array_equal(returned, copy)
    infos["robot_0"]["alignment"] = 99.0
    assert infos["robot_1"]["alignment"] != 99.0
    assert len({r for *_, r in kept}) > 1
