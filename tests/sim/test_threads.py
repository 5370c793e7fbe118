"""Thread counts: numba's parallel kernels must leave torch's intra-op thread count alone."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import pytest

from flockzoo.sim import _parallel
from flockzoo.sim.lidar import scans_in_parallel

FREE_CORES = _parallel.free_cores
"""The function itself (conftest.py replaces it in every test)."""

SCRIPT = """
import torch
torch.set_num_threads(1)
assert torch.get_num_threads() == 1
import numba
from flockzoo.batched import BatchedFlock
core = BatchedFlock(num_envs=8, n_agents=100, seed=0)  # large enough for every parallel kernel
core.reset()
for _ in range(3):
    core.step(torch.zeros(8, 100, 2))
print(torch.get_num_threads(), numba.get_num_threads(), numba.threading_layer())
"""


def test_parallel_kernels_keep_torch_on_the_threads_the_process_chose():
    """numba's OpenMP pool, when it starts, sets the OpenMP thread count torch's CPU ops read;
    a process that asked torch for one thread (the trainer's --threads 1) must keep one. In a
    fresh process, since the pool starts once per process."""
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=240
    )
    assert done.returncode == 0, done.stderr[-3000:]
    torch_threads, numba_threads, _layer = done.stdout.split()
    assert torch_threads == "1", done.stdout
    assert int(numba_threads) >= 1


def test_free_cores_counts_only_other_processes_cpu_time(monkeypatch):
    """Free cores = allowed cores - (their busy CPU time - this process's own) / wall time:
    this process's own threads, spinning ones included, are not load to avoid."""
    clock = iter([10.0, 11.0, 12.0])
    busy = iter([100.0, 101.5, 103.5])  # the two cores' busy seconds at each look
    own = iter([50.0, 51.0, 53.0])  # this process's CPU seconds at each look
    monkeypatch.setattr(_parallel, "_sample", _parallel._Sample())
    monkeypatch.setattr(_parallel.time, "monotonic", lambda: next(clock))
    monkeypatch.setattr(_parallel, "_allowed_cores", lambda: {0, 1})
    monkeypatch.setattr(_parallel, "_busy_seconds", lambda cores: next(busy))
    monkeypatch.setattr(_parallel, "_own_seconds", lambda: next(own))
    assert FREE_CORES() == 2.0  # first look: nothing to compare with yet
    assert FREE_CORES() == pytest.approx(1.5)  # others used half a core
    assert FREE_CORES() == pytest.approx(2.0)  # all busy time was this process's


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_kernels_run_serially_when_no_second_core_is_free(monkeypatch):
    """With one core free the dispatchers choose the serial builds; with all free, the
    parallel ones, on at most numba's thread count."""
    monkeypatch.setattr(_parallel, "free_cores", lambda: 1.2)
    assert _parallel.parallel_threads() == 1
    assert not scans_in_parallel(64, 100, 4)
    monkeypatch.setattr(_parallel, "free_cores", lambda: 64.0)
    assert _parallel.parallel_threads() == numba.get_num_threads() >= 2
    assert scans_in_parallel(64, 100, 4)


FORK_AFTER_TORCH = """
import multiprocessing as mp
import sys

import torch

from flockzoo.batched import BatchedFlock
from flockzoo.sim import _parallel


def reset(_):
    core = BatchedFlock(n_agents=9, backend="torch")
    core.reset(seed=0)
    core.step(torch.zeros((1, 9, 2)))
    return torch.get_num_threads()


if __name__ == "__main__":
    torch.set_num_threads(2)
    core = BatchedFlock(n_agents=9, backend="torch")
    core.reset(seed=0)
    for _ in range(3):
        core.step(torch.zeros((1, 9, 2)))
    if sys.argv[1] == "unguarded":
        _parallel._torch_cpu_world = False
    with mp.get_context("fork").Pool(1) as pool:
        print(pool.map(reset, [0]))
"""


@pytest.mark.skipif(sys.platform != "linux", reason="fork and GNU OpenMP: Linux")
def test_a_forked_child_of_a_torch_world_steps_torch_on_one_thread():
    """A parent that stepped a torch-backend world (the default for one world on a cold numba
    cache) has started torch's libgomp team; its forked child runs torch on one thread, where
    the first parallel op of its reset would otherwise wait forever."""
    out = subprocess.run(
        [sys.executable, "-c", FORK_AFTER_TORCH, "guarded"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[1]"
