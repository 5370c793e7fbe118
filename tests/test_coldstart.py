"""Cold start (`flockzoo.coldstart`): a torch world compiles nothing; the cache warm-up, in the
foreground and in the background (its marker, its lock); the metrics' uncompiled twins."""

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
from flockzoo.sim import _warm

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


def test_backend_auto_is_numba_in_the_suites_compile_mode():
    """tests/conftest.py sets FLOCKZOO_COLD_START=compile: auto is the compiled kernels on the
    CPU whatever the cache holds, so a test runs the same backend on every machine."""
    assert os.environ["FLOCKZOO_COLD_START"] == "compile"
    assert BatchedFlock(n_agents=N, backend="auto").world.backend == "numba"


def test_warm_cache_runs_each_version_and_dtype_with_a_progress_line(monkeypatch):
    calls = []
    monkeypatch.setattr(coldstart, "warm_kernels", lambda *args: calls.append(args))
    out = io.StringIO()
    timings = coldstart.warm_cache(versions=(0, 1), dtypes=("float32", "float64"), steps=3, out=out)
    pairs = [(v, d) for v in (0, 1) for d in ("float32", "float64")]
    assert calls == [(v, d, 3) for v, d in pairs]
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and all(line.startswith("flockzoo: compiling") for line in lines)
    assert list(timings) == [f"flock_v{v}, {d}" for v, d in pairs]


def test_the_command_line_defaults_to_what_parallel_env_runs(monkeypatch):
    calls = []
    monkeypatch.setattr(coldstart, "warm_kernels", lambda *args: calls.append(args))
    coldstart.main([])
    assert calls == [(1, "float32", 2)]
    coldstart.main(["--versions", "0", "--dtypes", "float32", "float64"])
    assert calls[1:] == [(0, "float32", 2), (0, "float64", 2)]


@pytest.fixture
def cache_folder(tmp_path, monkeypatch):
    """flockzoo's cache folder is an empty temporary one (the markers and the lock go there)."""
    monkeypatch.setattr(_warm, "cache_dir", lambda: tmp_path)
    return tmp_path


def test_warm_kernels_runs_the_small_and_the_large_builds_then_writes_the_marker(
    cache_folder, monkeypatch
):
    from flockzoo.sim import _parallel

    calls = []

    def run(version, num_envs, steps, n_agents, dtype):
        assert _warm.marker(version, dtype) is not None
        assert not _warm.marker(version, dtype).exists()  # written after every run
        calls.append((num_envs, n_agents, _parallel.free_cores()))

    monkeypatch.setattr(coldstart, "_warm_one", run)
    coldstart.warm_kernels(1, "float64")
    cores = float(os.cpu_count() or 1)
    assert calls == [(1, 9, 1.0), (2, 9, 1.0), (1, 100, cores), (64, 100, cores)]
    assert _warm.marker(1, "float64").is_file()
    assert not _warm.marker(1, "float32").exists()


def test_the_background_warm_up_writes_the_marker_and_releases_the_lock(cache_folder, monkeypatch):
    calls = []
    monkeypatch.setattr(coldstart, "_warm_one", lambda *args: calls.append(args))
    monkeypatch.setattr(_warm, "ready", lambda dispatchers: True)
    coldstart.background_main(["1", "float32"])
    assert len(calls) == len(coldstart.WARM_RUNS)
    assert _warm.is_warm(1, "float32")
    coldstart.background_main(["1", "float32"])  # warm already: nothing runs
    assert len(calls) == len(coldstart.WARM_RUNS)
    with _warm.warm_up_lock() as free:
        assert free


def test_a_background_warm_up_does_nothing_while_another_runs(cache_folder, monkeypatch):
    calls = []
    monkeypatch.setattr(coldstart, "_warm_one", lambda *args: calls.append(args))
    with _warm.warm_up_lock() as held:
        assert held
        coldstart.background_main(["1", "float32"])
    assert calls == []
    assert not _warm.marker(1, "float32").exists()


def test_a_failed_background_warm_up_leaves_its_traceback(cache_folder, monkeypatch):
    def fail(*args):
        raise RuntimeError("no LLVM today")

    monkeypatch.setattr(coldstart, "_warm_one", fail)
    with pytest.raises(RuntimeError):
        coldstart.background_main(["1", "float32"])
    assert "no LLVM today" in _warm.marker(1, "float32", ".failed").read_text()
    assert not _warm.marker(1, "float32").exists()


COLD_THEN_WARM = """
import sys
import time
import numpy as np
from numba.core.registry import CPUDispatcher
import flockzoo
env = flockzoo.parallel_env(n_agents=9)
seen = []
deadline = time.monotonic() + float(sys.argv[1])
while True:
    env.reset(seed=0)
    seen.append(env.backend)
    for _ in range(5):
        env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
    if env.backend == "numba" or time.monotonic() > deadline:
        break
    time.sleep(0.5)
compiled = sorted(
    f"{name}.{attr}"
    for name, module in list(sys.modules.items())
    if name.startswith("flockzoo")
    for attr, obj in vars(module).items()
    if isinstance(obj, CPUDispatcher) and sum(obj.stats.cache_misses.values())
)
print(seen[0], seen[-1], compiled)
"""


@pytest.mark.slow
def test_a_cold_process_starts_on_torch_and_moves_to_numba_after_the_warm_up(tmp_path):
    """End to end in fresh processes with an empty numba cache, in the default mode: the first
    starts on torch and the background warm-up; once that has finished, its next reset moves
    it to numba, which compiles nothing in the foreground; a second process runs numba from
    its first reset."""
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    env.pop("FLOCKZOO_COLD_START")

    def run(wait_s: float) -> str:
        out = subprocess.run(
            [sys.executable, "-c", COLD_THEN_WARM, str(wait_s)],
            env=env,
            capture_output=True,
            text=True,
            timeout=wait_s + 300,
            cwd=ROOT,
        )
        assert out.returncode == 0, out.stderr
        return out.stdout.strip().splitlines()[-1]

    assert run(600.0) == "torch numba []", list(cache.rglob("flockzoo-warm*"))
    assert list(cache.rglob("flockzoo-warm-*.json"))
    assert run(0.0) == "numba numba []"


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
    kwargs = {"version": version, "backend": "numba", "dtype": "float32", "n_agents": N}
    assert log[0] == ("make", num_envs, kwargs)
    expected = ["reset", "step", "state", "step", "state"]
    if num_envs > 1:
        expected = ["reset", "step", "step", "info_now"]
    assert log[1:] == [*expected, "hull_areas", "min_distances"]
