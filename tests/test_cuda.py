"""The CUDA path (vectorized torch backend); skipped where no GPU is present."""

from __future__ import annotations

import pytest
import torch

from flockzoo.batched import BatchedFlock

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")

N = 9


def test_cuda_core_matches_cpu_torch_backend():
    cpu = BatchedFlock(
        num_envs=4, n_agents=N, scenario="obstacles", backend="torch", dtype=torch.float64
    )
    gpu = BatchedFlock(
        num_envs=4, n_agents=N, scenario="obstacles", device="cuda", dtype=torch.float64
    )
    assert gpu.world.backend == "torch"
    torch.testing.assert_close(gpu.reset(seed=2).cpu(), cpu.reset(seed=2))
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        action = torch.rand((4, N, 2), generator=gen, dtype=torch.float64) * 2 - 1
        a, b = gpu.step(action.cuda()), cpu.step(action)
        torch.testing.assert_close(a.obs.cpu(), b.obs, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(a.info_table.cpu(), b.info_table, atol=1e-5, rtol=1e-5)


def test_cuda_torchrl_env_specs():
    from torchrl.envs.utils import check_env_specs

    from flockzoo.envs.torchrl import FlockingEnv

    check_env_specs(FlockingEnv(num_envs=8, n_agents=N, device="cuda", seed=0))
