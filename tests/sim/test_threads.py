"""Thread counts: numba's parallel kernels must leave torch's intra-op thread count alone."""

from __future__ import annotations

import subprocess
import sys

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
