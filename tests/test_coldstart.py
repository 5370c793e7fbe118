"""Cold start (`flockzoo.coldstart`): a torch world compiles nothing; the explicit cache warm-up;
the metrics' uncompiled twins."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
import torch

from flockzoo import coldstart, metrics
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


ROOT = Path(__file__).resolve().parent.parent

TORCH_RUN = """
import sys
import numpy as np
from numba.core.registry import CPUDispatcher
import flockzoo
from flockzoo import flock_v0

rng = np.random.default_rng(0)
for make, kwargs in (
    (flockzoo.parallel_env, {}),
    (flockzoo.parallel_env, {"scenario": "corridor", "n_agents": 4}),
    (flock_v0.parallel_env, {}),
):
    env = make(backend="torch", **kwargs)
    assert env.core.world.backend == "torch"
    env.reset(seed=0)
    for _ in range(20):
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
    env.state()
compiled = sorted(
    f"{name}.{attr}"
    for name, module in list(sys.modules.items())
    if name.startswith("flockzoo")
    for attr, obj in vars(module).items()
    if isinstance(obj, CPUDispatcher) and obj.signatures
)
print(compiled)
"""


def test_a_torch_world_compiles_no_numba_kernel_in_a_fresh_process(tmp_path):
    """Fresh process, empty numba cache: reset, steps, state() and infos on backend="torch"
    call no numba kernel, so none is compiled and nothing is written to the cache."""
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", TORCH_RUN],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
    assert not [p for p in cache.rglob("*") if p.is_file()]


def test_backend_auto_is_numba_on_the_cpu():
    """No cold-start switch: auto means the compiled kernels on the CPU, whatever the cache."""
    assert BatchedFlock(n_agents=N, backend="auto").world.backend == "numba"


def test_warm_cache_runs_each_configuration_with_a_progress_line(monkeypatch):
    calls = []
    monkeypatch.setattr(coldstart, "_warm_one", lambda *args: calls.append(args))
    out = io.StringIO()
    timings = coldstart.warm_cache(versions=(0, 1), num_envs=(1, 4), steps=3, out=out)
    assert calls == [(0, 1, 3), (0, 4, 3), (1, 1, 3), (1, 4, 3)]
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and all(line.startswith("flockzoo: compiling") for line in lines)
    assert list(timings) == [f"flock_v{v}, num_envs={n}" for v in (0, 1) for n in (1, 4)]


def test_the_command_line_defaults_to_what_parallel_env_runs(monkeypatch):
    calls = []
    monkeypatch.setattr(coldstart, "_warm_one", lambda *args: calls.append(args))
    coldstart.main([])
    assert calls == [(1, 1, 2)]
    coldstart.main(["--versions", "0", "--num-envs", "1", "8"])
    assert calls[1:] == [(0, 1, 2), (0, 8, 2)]


class _Recorder:
    """A stand-in env / batched core that records what the warm-up asks of it."""

    def __init__(self, log: list, num_envs: int = 1, **kwargs: object) -> None:
        self.log, self.num_envs, self.n_agents = log, num_envs, N
        self.agents = [f"robot_{i}" for i in range(N)]
        self.world = self.core = self
        self.pos = torch.zeros((num_envs, N, 2))
        log.append(("make", num_envs, kwargs))

    def __getattr__(self, name: str) -> object:
        return lambda *args, **kwargs: self.log.append(name)


@pytest.mark.parametrize(("version", "num_envs"), [(1, 1), (0, 3)])
def test_a_warm_up_runs_the_intended_configuration_on_numba(version, num_envs, monkeypatch):
    """What `_warm_one` builds and calls (the envs are stand-ins: nothing compiles here)."""
    log: list = []
    monkeypatch.setattr(
        "flockzoo.envs.versions.module_functions",
        lambda v: (lambda **kw: _Recorder(log, version=v, **kw), None, None),
    )
    monkeypatch.setattr("flockzoo.batched.BatchedFlock", lambda **kw: _Recorder(log, **kw))
    monkeypatch.setattr(metrics, "hull_areas", lambda pts: log.append("hull_areas"))
    monkeypatch.setattr(metrics, "min_distances", lambda pts: log.append("min_distances"))
    coldstart._warm_one(version, num_envs, steps=2)
    assert log[0] == ("make", num_envs, {"version": version, "backend": "numba"})
    expected = ["reset", "step", "state", "step", "state"]
    if num_envs > 1:
        expected = ["reset", "step", "step", "info_now"]
    assert log[1:] == [*expected, "hull_areas", "min_distances"]
