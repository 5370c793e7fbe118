"""Copies, pickles and worker processes: the ways outside code duplicates an env.

Vector-env wrappers (SuperSuit, Gymnasium's AsyncVectorEnv), TorchRL collectors and
``multiprocessing`` pools deep-copy or pickle envs. A copy must then behave exactly like the
original from that moment on, share no state with it, and end its episodes at ``max_cycles``.
"""

from __future__ import annotations

import copy
import multiprocessing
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


# --- wrappers and worker processes that copy envs --------------------------------------------


@pytest.mark.parametrize("num_cpus", [0, pytest.param(2, marks=pytest.mark.slow)])
def test_supersuit_vector_env_episodes_end_at_max_cycles(num_cpus):
    ss = pytest.importorskip("supersuit", reason='needs the dev extra: pip install ".[dev]"')
    env = flockzoo.parallel_env(n_agents=N_AGENTS, max_cycles=20)
    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env),
        num_vec_envs=2,
        num_cpus=num_cpus,
        base_class="gymnasium",
    )
    try:
        venv.reset(seed=0)
        ended = []
        for t in range(1, 46):
            _, _, terminated, truncated, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
            assert not terminated.any()
            if truncated.any():
                assert truncated.all()  # 2 copies x 9 robots, all at once
                ended.append(t)
            else:
                # the time of step t of the episode, counted from the last auto-reset
                assert infos[0]["time"] == pytest.approx((t - 20 * len(ended)) * DT)
        assert ended == [20, 40]
    finally:
        venv.close()


def _run_until_truncation(payload: bytes) -> tuple[int, float]:
    """Worker: unpickle an env mid-episode and step it to its episode's end."""
    env = pickle.loads(payload)
    for steps in range(1, 10 * MAX_CYCLES):
        _, _, terminated, truncated, infos = env.step(
            {a: np.zeros(2, np.float32) for a in env.agents}
        )
        if all(truncated.values()) or any(terminated.values()):
            return steps, infos["robot_0"]["time"]
    return -1, infos["robot_0"]["time"]


@pytest.mark.slow
@pytest.mark.parametrize("start_method", ["spawn", "fork"])
def test_a_pickled_env_runs_to_truncation_in_a_worker_process(start_method):
    if start_method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {start_method} start method on this platform")
    env = flockzoo.parallel_env(n_agents=N_AGENTS, max_cycles=MAX_CYCLES)
    env.reset(seed=0)
    env.step({a: np.zeros(2, np.float32) for a in env.agents})
    with multiprocessing.get_context(start_method).Pool(1) as pool:
        steps, time = pool.apply_async(_run_until_truncation, (pickle.dumps(env),)).get(120)
    assert steps == MAX_CYCLES - 1
    assert time == pytest.approx(MAX_CYCLES * DT)


def _step_received(env: BatchedFlock, queue) -> None:
    """Worker: step an env received through torch.multiprocessing, report its info."""
    result = None
    for _ in range(3):
        result = env.step(torch.zeros(NUM_ENVS, N_AGENTS, 2))
    # as a NumPy array: a tensor would travel as a shared-memory handle that the parent can
    # only open while this process is alive (a race with its exit)
    queue.put(result.info_table.numpy().copy())


@pytest.mark.slow
def test_an_env_sent_through_torch_multiprocessing_shares_nothing():
    # torch.multiprocessing would move pickled tensors into shared memory: the receiver would
    # step the sender's state and the sender's numpy views would dangle
    import torch.multiprocessing as torch_mp

    sent, twin = (BatchedFlock(num_envs=NUM_ENVS, n_agents=N_AGENTS, seed=4) for _ in range(2))
    sent.reset()
    twin.reset()
    ctx = torch_mp.get_context("spawn")
    queue = ctx.Queue()
    worker = ctx.Process(target=_step_received, args=(sent, queue))
    worker.start()
    received = torch.from_numpy(queue.get(timeout=120))
    worker.join(60)
    assert worker.exitcode == 0
    for _ in range(3):
        want = twin.step(torch.zeros(NUM_ENVS, N_AGENTS, 2))
    torch.testing.assert_close(received, want.info_table, rtol=0, atol=0)
    # the sender is untouched by the worker's steps and keeps working
    for _ in range(3):
        got = sent.step(torch.zeros(NUM_ENVS, N_AGENTS, 2))
    torch.testing.assert_close(got.info_table, want.info_table, rtol=0, atol=0)
    assert torch.equal(sent.steps, torch.full((NUM_ENVS,), 3))


@pytest.mark.slow
def test_torchrl_collector_given_env_instances_truncates_at_max_cycles():
    collectors = pytest.importorskip("torchrl.collectors")
    envs = [FlockingEnv(n_agents=N_AGENTS, max_cycles=5, seed=i) for i in range(2)]
    for env in envs:
        env.rollout(3)  # instances mid-episode, as a user may hand them over
    collector = collectors.MultiSyncCollector(
        envs, policy=None, frames_per_batch=24, total_frames=24
    )
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    truncated = batch["next", "truncated"].reshape(2, 12)
    time = batch["next", "info", "time"].reshape(2, 12)
    # each worker's collector resets its env, then episodes end every 5 steps
    expected = torch.zeros(12, dtype=torch.bool)
    expected[[4, 9]] = True
    assert torch.equal(truncated, expected.expand(2, 12))
    steps = torch.tensor([1, 2, 3, 4, 5, 1, 2, 3, 4, 5, 1, 2], dtype=time.dtype)
    torch.testing.assert_close(time, (steps * DT).expand(2, 12))


# --- fork after the multi-threaded kernels ran --------------------------------------------------


def _step_large_flock(seed: int) -> np.ndarray:
    """Worker: build and step an n = 100 env (parallel LiDAR size), return its last info."""
    env = BatchedFlock(num_envs=1, n_agents=100, seed=seed)
    env.reset()
    for _ in range(3):
        result = env.step(torch.full((1, 100, 2), 0.5))
    return result.info_table.numpy()


def test_fork_workers_run_after_the_parent_stepped_a_large_flock():
    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork start method on this platform")
    # the parent runs the multi-threaded kernels first (GNU OpenMP would kill fork children)
    want = [_step_large_flock(seed) for seed in range(2)]
    with multiprocessing.get_context("fork").Pool(2) as pool:
        got = pool.map_async(_step_large_flock, range(2)).get(timeout=60)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)  # the children's serial kernels: same numbers
