"""The CUDA path (vectorized torch backend); skipped where no GPU is present."""

from __future__ import annotations

import pytest
import torch

from flockzoo.batched import BatchedFlock

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")

N = 9


@pytest.mark.parametrize("options", [{}, {"path_lookahead": 3.0}])
def test_cuda_core_matches_cpu_torch_backend(options):
    """Same spawn, same first step (no contact can happen yet: spawn leaves 0.1 m gaps); later
    steps draw contact headings from the device's own generator, so only invariants."""
    cpu = BatchedFlock(
        num_envs=4,
        n_agents=N,
        scenario="obstacles",
        backend="torch",
        dtype=torch.float64,
        **options,
    )
    gpu = BatchedFlock(
        num_envs=4,
        n_agents=N,
        scenario="obstacles",
        device="cuda",
        dtype=torch.float64,
        **options,
    )
    assert gpu.world.backend == "torch"
    torch.testing.assert_close(gpu.reset(seed=2).cpu(), cpu.reset(seed=2))
    action = (
        torch.rand((4, N, 2), generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2
        - 1
    )
    a, b = gpu.step(action.cuda()), cpu.step(action)
    torch.testing.assert_close(a.obs.cpu(), b.obs, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a.info_table.cpu(), b.info_table, atol=1e-5, rtol=1e-5)
    for _ in range(50):
        result = gpu.step(torch.rand((4, N, 2), device="cuda", dtype=torch.float64) * 2 - 1)
    assert torch.isfinite(result.obs).all()
    pos = gpu.world.pos
    d = (pos.unsqueeze(1) - pos.unsqueeze(2)).norm(dim=-1) + torch.eye(N, device="cuda") * 9
    assert d.min() >= 2 * gpu.config.robot_radius - 1e-6


def test_cuda_torchrl_env_specs():
    from torchrl.envs.utils import check_env_specs

    from flockzoo.envs.torchrl import FlockingEnv

    check_env_specs(FlockingEnv(num_envs=8, n_agents=N, device="cuda", seed=0))
