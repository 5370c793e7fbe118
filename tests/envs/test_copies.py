"""Copies, pickles and worker processes: the ways outside code duplicates an env.

Vector-env wrappers (SuperSuit, Gymnasium's AsyncVectorEnv), TorchRL collectors and
``multiprocessing`` pools deep-copy or pickle envs. A copy must then behave exactly like the
original from that moment on, share no state with it, and end its episodes at ``max_cycles``.
"""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
import torch

import flockzoo
from flockzoo.batched import INFO_KEYS, BatchedFlock
from flockzoo.envs.torchrl import FlockingEnv

MAX_CYCLES = 6
N_AGENTS = 9
NUM_ENVS = 2
DT = flockzoo.FlockConfig().dt


# --- one driver per env: reset / step with the same actions, return comparable arrays -------


class ParallelDriver:
    name = "parallel_env"

    @staticmethod
    def make():
        return flockzoo.parallel_env(n_agents=N_AGENTS, max_cycles=MAX_CYCLES)

    @staticmethod
    def needs_reset(env) -> bool:
        return not env.agents

    @staticmethod
    def reset(env, seed):
        obs, infos = env.reset(seed=seed)
        return [np.stack(list(obs.values())), _info_rows(infos)]

    @staticmethod
    def step(env, action):
        actions = dict(zip(env.agents, action[0], strict=True))
        obs, rew, term, trunc, infos = env.step(actions)
        record = [
            np.stack(list(obs.values())),
            np.array(list(rew.values())),
            np.array(list(term.values())),
            np.array(list(trunc.values())),
            _info_rows(infos),
        ]
        return record, bool(all(trunc.values())), infos["robot_0"]["time"]


class BatchedDriver:
    name = "BatchedFlock"

    @staticmethod
    def make():
        return BatchedFlock(num_envs=NUM_ENVS, n_agents=N_AGENTS, max_cycles=MAX_CYCLES)

    @staticmethod
    def needs_reset(env) -> bool:
        return env._obs is None or bool((env.steps >= MAX_CYCLES).any())

    @staticmethod
    def reset(env, seed):
        return [env.reset(seed=seed).numpy()]

    @staticmethod
    def step(env, action):
        result = env.step(torch.from_numpy(action))
        record = [x.numpy() for x in result]
        time = result.info["time"]
        assert torch.equal(time, time[:1].expand_as(time))  # the worlds were reset together
        return record, bool(result.truncated.all()), float(time[0])


class TorchRLDriver:
    name = "FlockingEnv"

    @staticmethod
    def make():
        return FlockingEnv(num_envs=NUM_ENVS, n_agents=N_AGENTS, max_cycles=MAX_CYCLES)

    @staticmethod
    def needs_reset(env) -> bool:
        return BatchedDriver.needs_reset(env.core)

    @staticmethod
    def reset(env, seed):
        if seed is not None:
            env.set_seed(seed)
        return _td_leaves(env.reset())

    @staticmethod
    def step(env, action):
        td = env.full_action_spec.zero()
        td["robot", "action"] = torch.from_numpy(action)
        out = env.step(td)["next"]
        time = out["info", "time"]
        return _td_leaves(out), bool(out["truncated"].all()), float(time[0])


DRIVERS = [ParallelDriver, BatchedDriver, TorchRLDriver]


def _info_rows(infos: dict) -> np.ndarray:
    return np.array([[info[k] for k in INFO_KEYS] for info in infos.values()])


def _td_leaves(td) -> list[np.ndarray]:
    keys = sorted(td.keys(include_nested=True, leaves_only=True), key=str)
    return [np.asarray(td[k].numpy()) for k in keys]


def _copy(env, method: str):
    if method == "deepcopy":
        return copy.deepcopy(env)
    if method == "pickle":
        return pickle.loads(pickle.dumps(env))
    cloudpickle = pytest.importorskip("cloudpickle")
    return cloudpickle.loads(cloudpickle.dumps(env))


def _actions(steps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (steps, NUM_ENVS, N_AGENTS, 2)).astype(np.float32)


def play(driver, env, count: int | None, actions) -> tuple[list[np.ndarray], int]:
    """Drive ``env``, ``count`` steps into its episode (None: never reset), through
    ``actions``, resetting at every episode end (seed 0 on the first reset of a never-reset
    env, the env's own generators after that). Check that every episode truncates at
    MAX_CYCLES with the info time advancing by dt; return every output and the number of
    episode ends."""
    records: list[np.ndarray] = []
    ends = 0
    for action in actions:
        if driver.needs_reset(env):
            records += driver.reset(env, seed=0 if count is None else None)
            count = 0
            continue
        record, truncated, time = driver.step(env, action)
        records += record
        count += 1
        assert time == pytest.approx(count * DT)
        assert truncated == (count == MAX_CYCLES), f"step {count} of an episode"
        ends += truncated
    return records, ends


def bring_to(driver, moment: str):
    """A new env and its step count in the episode (None: never reset) at ``moment``."""
    env = driver.make()
    if moment == "fresh":
        return env, None
    driver.reset(env, seed=3)
    steps = 3 if moment == "mid_episode" else MAX_CYCLES
    for action in _actions(steps, seed=5):
        driver.step(env, action)
    assert driver.needs_reset(env) == (moment == "episode_end")
    return env, steps


@pytest.mark.parametrize("moment", ["fresh", "mid_episode", "episode_end"])
@pytest.mark.parametrize("method", ["deepcopy", "pickle", "cloudpickle"])
@pytest.mark.parametrize("driver", DRIVERS, ids=lambda d: d.name)
def test_a_copy_behaves_exactly_like_the_original_and_shares_nothing(driver, method, moment):
    original, count = bring_to(driver, moment)
    clone = _copy(original, method)
    actions = _actions(2 * MAX_CYCLES + 4, seed=11)
    # the copy runs first: had it shared state with the original, the original would then
    # start from where the copy left off and the two records would differ
    clone_records, clone_ends = play(driver, clone, count, actions)
    original_records, original_ends = play(driver, original, count, actions)
    assert clone_ends == original_ends >= 1
    assert len(clone_records) == len(original_records)
    for got, want in zip(clone_records, original_records, strict=True):
        np.testing.assert_array_equal(got, want)
