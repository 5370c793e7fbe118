"""Cold start (`flockzoo.coldstart`): the torch path while the kernels build, then numba."""

from __future__ import annotations

import pickle

import numba
import numpy as np
import pytest
import torch

from flockzoo import batched, coldstart, metrics
from flockzoo.batched import BatchedFlock

N = 9


def _points(rng: np.random.Generator) -> np.ndarray:
    """(B, n, 2) float64 flocks with the hull's hard cases: duplicates, equal x, a line."""
    pts = rng.normal(size=(6, 12, 2))
    pts[1, 6:] = pts[1, :6]  # duplicated points
    pts[2, :, 0] = np.round(pts[2, :, 0])  # runs of equal x
    pts[3, :, 1] = 2.0 * pts[3, :, 0] + 1.0  # collinear
    pts[4] = 0.25  # coincident
    return pts


@pytest.mark.parametrize("seed", range(5))
def test_metric_twins_give_the_compiled_results_bit_for_bit(seed, monkeypatch):
    pts = _points(np.random.default_rng(seed))
    compiled = metrics.hull_areas(pts), metrics.min_distances(pts)
    monkeypatch.setattr(metrics, "ready", lambda kernels: False)
    twins = metrics._hull_areas(pts), metrics._min_distances(pts)
    for a, b in zip(compiled, twins, strict=True):
        assert np.array_equal(a, b)
    for n in (1, 2):
        assert np.array_equal(metrics._hull_areas(pts[:, :n]), metrics.hull_areas(pts[:, :n]))
        assert np.array_equal(metrics._min_distances(pts[:, :n]), metrics.min_distances(pts[:, :n]))


def test_ready_sees_compiled_and_uncached_kernels():
    @numba.njit(cache=False)
    def double(x):  # pragma: no cover - compiled
        return 2 * x

    assert not coldstart.ready((double,))
    double(1)
    assert coldstart.ready((double,))


class _FakeBuild:
    """A background build that reports done after `steps` polls (no process)."""

    def __init__(self, world: object, steps: int = 5) -> None:
        self.polls, self.steps = 0, steps

    def done(self, kernels: object) -> bool:
        self.polls += 1
        return self.polls > self.steps


@pytest.mark.parametrize("num_envs", [1, 3])
def test_a_cold_world_runs_on_torch_then_moves_to_numba_within_the_step_tolerance(
    num_envs, monkeypatch
):
    """Cold: the first steps are the torch backend's bit for bit; after the build is done the
    world is on numba and agrees with a world that was on numba from the start to the
    tolerance of the compiled step against the torch step (float64 state)."""
    monkeypatch.setattr(batched, "ready", lambda kernels: False)
    monkeypatch.setattr(batched, "Build", _FakeBuild)

    def make(backend: str) -> BatchedFlock:
        return BatchedFlock(
            num_envs=num_envs,
            n_agents=N,
            scenario="corridor",
            backend=backend,
            dtype=torch.float64,
            max_cycles=50,
        )

    cold, torch_world, numba_world = make("auto"), make("torch"), make("numba")
    assert cold.world.backend == "torch"
    results = [env.reset(seed=3) for env in (cold, torch_world, numba_world)]
    assert torch.equal(results[0], results[1])
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        action = torch.rand((num_envs, N, 2), generator=gen, dtype=torch.float64) * 2 - 1
        c, t, n = (env.step(action) for env in (cold, torch_world, numba_world))
        if cold.world.backend == "torch":
            assert torch.equal(c.obs, t.obs) and torch.equal(c.reward, t.reward)
        torch.testing.assert_close(c.obs, n.obs, atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(c.reward, n.reward, atol=1e-6, rtol=1e-9)
        torch.testing.assert_close(c.info_table, n.info_table, atol=1e-9, rtol=1e-9)
        assert torch.equal(c.terminated, n.terminated)
    assert cold.world.backend == "numba" and cold._build is None
    if num_envs == 1:  # the PettingZoo env's one-call step runs on the moved world
        action = np.zeros((1, N, 2))
        assert np.isfinite(cold._step_arrays(action)[0]).all()


def test_a_cold_world_pickles_and_its_copy_moves_once_the_cache_is_warm(monkeypatch):
    monkeypatch.setattr(batched, "ready", lambda kernels: False)
    monkeypatch.setattr(coldstart, "ready", lambda kernels: False)  # not cached yet
    monkeypatch.setattr(batched, "Build", lambda world: coldstart.Build.__new__(coldstart.Build))
    cold = BatchedFlock(num_envs=1, n_agents=N, backend="auto")
    cold._build.__dict__.update(_process=None, _next_check=0.0)  # no process
    copy = pickle.loads(pickle.dumps(cold))
    assert copy.world.backend == "torch" and copy._build is not None
    copy.reset(seed=0)
    assert copy.world.backend == "torch"
    monkeypatch.setattr(coldstart, "ready", lambda kernels: True)  # now cached
    copy._build._next_check = 0.0
    copy.reset(seed=0)
    assert copy.world.backend == "numba"


def test_the_background_build_steps_a_pickled_world_on_numba(tmp_path, monkeypatch):
    """What the background process runs, in this process (the kernels are cached here)."""
    monkeypatch.setenv(coldstart.COMPILE_ENV, "1")
    monkeypatch.setattr(coldstart.os, "nice", lambda increment: 0)
    world = BatchedFlock(num_envs=1, n_agents=N, backend="torch")
    path = tmp_path / "world.pkl"
    path.write_bytes(pickle.dumps(world))
    coldstart._build(str(path))
    assert not path.exists()
