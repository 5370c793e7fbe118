"""Maps per episode: `reset(options={"scenario_seed": k})` and `FlockConfig.map_seeds`.

A seeded scenario (obstacles, the procedural family) is a family of maps. An env switches map
at reset, keeps its spaces, and behaves as an env built on that map; per-episode draws are a
function of the reset seed; copies and pickles taken after a switch carry the new map.
"""

from __future__ import annotations

import copy
import itertools
import pickle

import numpy as np
import pytest
import torch
from pettingzoo.test import api_test, parallel_api_test

import flockzoo
from flockzoo.batched import BatchedFlock
from flockzoo.scenarios.procedural import EVAL_SEED_START

N = 9


def zero_actions(env) -> dict:
    return {a: np.zeros(2, np.float32) for a in env.agents}


def stacked(observations: dict) -> np.ndarray:
    return np.stack(list(observations.values()))


def walls(env) -> np.ndarray:
    return env.scenario.wall_segments()


def rollout(env, steps: int, seed: int = 5) -> list[np.ndarray]:
    """Observations and rewards of `steps` seeded random steps, resetting (no seed) at every
    episode end."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        if not env.agents:
            out.append(stacked(env.reset()[0]))
            continue
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rew, *_ = env.step(actions)
        out += [stacked(obs), np.array(list(rew.values()))]
    return out


@pytest.mark.parametrize("scenario", ["procedural", "obstacles"])
def test_reset_on_a_map_seed_is_the_episode_of_an_env_built_on_it(scenario):
    switched = flockzoo.parallel_env(N, scenario, max_cycles=50)
    built = flockzoo.parallel_env(N, scenario, max_cycles=50, scenario_seed=7)
    first = switched.reset(seed=4)[0]
    before = walls(switched)
    obs, infos = switched.reset(seed=4, options={"scenario_seed": 7})
    want, want_infos = built.reset(seed=4)
    assert not np.array_equal(before, walls(switched))  # the map did change
    np.testing.assert_array_equal(walls(switched), walls(built))
    np.testing.assert_array_equal(stacked(obs), stacked(want))
    assert not np.array_equal(stacked(obs), stacked(first))
    assert infos == want_infos
    assert switched.observation_space("robot_0") == built.observation_space("robot_0")
    assert switched.state_space == built.state_space
    for got, expected in zip(rollout(switched, 12), rollout(built, 12), strict=True):
        np.testing.assert_array_equal(got, expected)
    # without the option the env stays on the map it was switched to
    switched.reset(seed=1)
    built.reset(seed=1)
    np.testing.assert_array_equal(walls(switched), walls(built))
    np.testing.assert_array_equal(switched.state(), built.state())


def map_sequence(env, seed: int, episodes: int) -> tuple[list[int], list, list]:
    """The map seeds, walls and first observations of `episodes` resets, the first with
    `seed`."""
    seeds, shapes, firsts = [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed if episode == 0 else None)
        seeds.append(env.core.scenario_seed)
        shapes.append(walls(env))
        firsts.append(stacked(obs))
    return seeds, shapes, firsts


@pytest.mark.parametrize(("mode", "low", "high"), [
    ("train", 0, EVAL_SEED_START),
    ("held_out", EVAL_SEED_START, 2**32),
])  # fmt: skip
def test_per_episode_maps_change_and_follow_the_reset_seed(mode, low, high):
    env = flockzoo.parallel_env(N, "procedural", max_cycles=3, map_seeds=mode)
    seeds, shapes, firsts = map_sequence(env, seed=3, episodes=4)
    assert len(set(seeds)) == 4 and all(low <= s < high for s in seeds), seeds
    for a, b in itertools.pairwise(shapes):
        assert a.shape != b.shape or not np.array_equal(a, b)  # the walls change every episode
    again = flockzoo.parallel_env(N, "procedural", max_cycles=3, map_seeds=mode)
    seeds_again, _, firsts_again = map_sequence(again, seed=3, episodes=4)
    assert seeds_again == seeds
    for got, want in zip(firsts_again, firsts, strict=True):
        np.testing.assert_array_equal(got, want)
    assert map_sequence(again, seed=4, episodes=4)[0] != seeds
    # an episode on a drawn map is the episode of an env built on that map
    built = flockzoo.parallel_env(N, "procedural", max_cycles=3, scenario_seed=seeds[0])
    np.testing.assert_array_equal(stacked(built.reset(seed=3)[0]), firsts[0])


def test_the_map_generator_leaves_spawns_and_contacts_as_they_were():
    """Map draws have a generator of their own: on one map, per-episode draws or not, the
    same reset seed gives the same episode."""
    drawn = flockzoo.parallel_env(N, "procedural", max_cycles=20, map_seeds="train")
    drawn.reset(seed=8)
    fixed = flockzoo.parallel_env(
        N, "procedural", max_cycles=20, scenario_seed=drawn.core.scenario_seed
    )
    np.testing.assert_array_equal(stacked(drawn.reset(seed=8)[0]), stacked(fixed.reset(seed=8)[0]))
    for got, want in zip(rollout(drawn, 10), rollout(fixed, 10), strict=True):
        np.testing.assert_array_equal(got, want)


def test_training_and_held_out_maps_are_disjoint_for_the_same_reset_seeds():
    seen = {}
    for mode in ("train", "held_out"):
        env = flockzoo.parallel_env(N, "procedural", max_cycles=3, map_seeds=mode)
        seen[mode] = {s for seed in range(5) for s in map_sequence(env, seed, 3)[0]}
    assert max(seen["train"]) < EVAL_SEED_START <= min(seen["held_out"])


def test_resume_restores_the_map_generator():
    core = BatchedFlock(1, N, "procedural", map_seeds="train")
    core.reset(seed=2)
    state = core.rng_state()
    core.reset()
    want = core.scenario_seed
    other = BatchedFlock(1, N, "procedural", map_seeds="train")
    other.set_rng_state(state)
    other.reset()
    assert other.scenario_seed == want


# --- invalid requests name the key ----------------------------------------------------------


@pytest.mark.parametrize(("value", "error"), [
    (-1, ValueError), (1.5, TypeError), ("3", TypeError), (True, TypeError), (None, TypeError),
])  # fmt: skip
def test_bad_scenario_seed_option_names_the_key(value, error):
    env = flockzoo.parallel_env(N, "procedural")
    with pytest.raises(error, match="reset option 'scenario_seed' must be"):
        env.reset(seed=0, options={"scenario_seed": value})
    env.reset(seed=0)  # still usable


def test_scenario_seed_for_a_scenario_without_seeds_raises():
    env = flockzoo.parallel_env(N, "open")
    with pytest.raises(
        ValueError, match=r"scenario_seed=3 given, but scenario 'open' is not seeded"
    ):
        env.reset(seed=0, options={"scenario_seed": 3})
    with pytest.raises(ValueError, match=r"FlockConfig.map_seeds='train'.*'open' is not seeded"):
        flockzoo.parallel_env(N, "open", map_seeds="train")
    with pytest.raises(ValueError, match=r"FlockConfig.map_seeds must be one of 'fixed'"):
        flockzoo.parallel_env(N, "procedural", map_seeds="per_episode")


def test_unknown_reset_option_still_only_warns():
    env = flockzoo.parallel_env(N, "procedural")
    with pytest.warns(UserWarning, match=r"'level' ignored: flock_v0 understands 'scenario_seed'"):
        env.reset(seed=0, options={"level": 2, "scenario_seed": 4})
    assert env.core.scenario_seed == 4  # the known key was used


def test_batched_map_switch_needs_every_world():
    core = BatchedFlock(2, N, "procedural")
    core.reset(seed=0)
    with pytest.raises(ValueError, match="scenario_seed needs a reset of every world"):
        core.reset(mask=torch.tensor([True, False]), scenario_seed=3)
    core.reset(mask=torch.tensor([True, True]), scenario_seed=3)  # every world: fine
    assert core.scenario_seed == 3
    core.set_scenario("procedural", 5)
    with pytest.raises(RuntimeError, match="call reset"):
        core.step(torch.zeros(2, N, 2))
    with pytest.raises(RuntimeError, match="reset every world"):
        core.reset(mask=torch.tensor([True, False]))
    core.reset()
    core.step(torch.zeros(2, N, 2))


def test_partial_resets_keep_the_drawn_map():
    core = BatchedFlock(2, N, "procedural", map_seeds="train", max_cycles=50)
    core.reset(seed=0)
    first = core.scenario_seed
    core.step(torch.zeros(2, N, 2))
    core.reset(mask=torch.tensor([False, True]))
    assert core.scenario_seed == first
    core.reset()
    assert core.scenario_seed != first


# --- conformance and copies ---------------------------------------------------------------------


def test_pettingzoo_api_tests_pass_with_a_map_per_episode():
    parallel_api_test(
        flockzoo.parallel_env(N, "procedural", max_cycles=30, map_seeds="train"), num_cycles=80
    )
    api_test(flockzoo.env(N, "procedural", max_cycles=15, map_seeds="train"), num_cycles=40)


@pytest.mark.parametrize("method", ["deepcopy", "pickle"])
@pytest.mark.parametrize("switch", ["option", "per_episode"])
def test_a_copy_after_a_map_switch_steps_like_the_original(method, switch):
    options = {"map_seeds": "train"} if switch == "per_episode" else {}
    env = flockzoo.parallel_env(N, "procedural", max_cycles=4, **options)
    env.reset(seed=1)
    env.reset(options={"scenario_seed": 9} if switch == "option" else None)
    env.step(zero_actions(env))
    clone = copy.deepcopy(env) if method == "deepcopy" else pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(walls(clone), walls(env))
    # the clone runs first: shared state would make the original's record differ; two more
    # episodes end at max_cycles and (per_episode) draw the same next maps
    got, maps_got = rollout(clone, 11), clone.core.scenario_seed
    want, maps_want = rollout(env, 11), env.core.scenario_seed
    assert maps_got == maps_want
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_a_pickled_core_after_set_scenario_steps_and_truncates_like_the_original(backend):
    core = BatchedFlock(2, N, "procedural", max_cycles=3, backend=backend)
    core.set_scenario("procedural_aisles", 11)
    core.reset(seed=0)
    core.step(torch.full((2, N, 2), 0.5))
    clone = pickle.loads(pickle.dumps(core))
    # the clone first, as above
    got, want = (
        [engine.step(torch.full((2, N, 2), 0.5)) for _ in range(2)] for engine in (clone, core)
    )
    for a, b in zip(got, want, strict=True):
        for x, y in zip(a, b, strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert bool(got[-1].truncated.all())  # the compiled views count the clone's steps
    assert clone.scenario.name == core.scenario.name == "procedural_aisles_s11"


def test_the_torchrl_env_of_one_world_draws_a_map_per_episode():
    pytest.importorskip("torchrl")
    from flockzoo.envs.torchrl import FlockingEnv

    def maps_of(seed: int) -> list[int]:
        env = FlockingEnv(1, N, "procedural", max_cycles=3, seed=seed, map_seeds="train")
        seen = []

        def policy(td):
            seen.append(env.core.scenario_seed)
            return td.update(env.full_action_spec.zero())

        env.rollout(9, policy, break_when_any_done=False)  # partial resets of world 0
        return seen

    seen = maps_of(0)
    assert len(set(seen)) == 3 and seen == [s for s in dict.fromkeys(seen) for _ in range(3)]
    # the PettingZoo env with the same seed meets the same maps
    env = flockzoo.parallel_env(N, "procedural", max_cycles=3, map_seeds="train")
    assert map_sequence(env, seed=0, episodes=3)[0] == list(dict.fromkeys(seen))
    assert maps_of(0) == seen != maps_of(1)
