"""What `backend="auto"` runs on the CPU (`flockzoo.sim._warm`): torch and one background
warm-up while numba's cache is cold, numba once the warm-up's marker is there; the modes of
`FLOCKZOO_COLD_START`; the warm-up lock; folders that cannot be written.

No test here starts a real background process (`subprocess.Popen` is a recorder); the one that
compiles into an empty cache is in tests/test_coldstart.py, marked slow.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch

import flockzoo
from flockzoo.batched import BatchedFlock
from flockzoo.sim import _warm

N = 9


class _Starts:
    """Records what `subprocess.Popen` was asked to start."""

    def __init__(self) -> None:
        self.calls: list[tuple[list[str], dict]] = []

    def __call__(self, args: list[str], **kwargs: object) -> None:
        self.calls.append((args, kwargs))


@pytest.fixture
def cold(tmp_path, monkeypatch):
    """An empty cache folder, the default mode, and a recorder in place of `Popen`."""
    folder = tmp_path / "cache"
    folder.mkdir()
    monkeypatch.setattr(_warm, "cache_dir", lambda: folder)
    monkeypatch.setattr(_warm, "_launched", set())
    monkeypatch.delenv(_warm.ENV_VAR, raising=False)
    starts = _Starts()
    monkeypatch.setattr(_warm.subprocess, "Popen", starts)
    return folder, starts


def _mark_warm(monkeypatch, version: int = 1, dtype: str = "float32") -> None:
    marker = _warm.marker(version, dtype)
    assert marker is not None
    marker.write_text("{}")
    monkeypatch.setattr(_warm, "ready", lambda dispatchers: True)  # numba's index: this CPU's


def test_auto_runs_torch_and_starts_one_warm_up_while_the_cache_is_cold(cold):
    folder, starts = cold
    assert BatchedFlock(cold_start=True, n_agents=N).world.backend == "torch"
    assert flockzoo.parallel_env(n_agents=N).backend == "torch"
    assert len(starts.calls) == 1  # one start per key and process
    args, kwargs = starts.calls[0]
    assert args[-3:] == ["1", "float32", str(folder / _warm.LOCK_NAME)]
    assert kwargs["env"][_warm.ENV_VAR] == "compile"  # the warm-up's own envs never recurse
    assert kwargs["start_new_session"]
    assert (folder / _warm.LOG_NAME).is_file()


def test_each_task_version_and_dtype_has_its_own_warm_up(cold):
    _, starts = cold
    BatchedFlock(cold_start=True, n_agents=N, version=0)
    BatchedFlock(cold_start=True, n_agents=N, dtype=torch.float64)
    assert [args[-3:-1] for args, _ in starts.calls] == [["0", "float32"], ["1", "float64"]]


def test_auto_runs_numba_once_the_warm_up_marked_the_cache(cold, monkeypatch):
    _, starts = cold
    _mark_warm(monkeypatch)
    assert BatchedFlock(cold_start=True, n_agents=N).world.backend == "numba"
    assert flockzoo.parallel_env(n_agents=N).backend == "numba"
    assert (
        BatchedFlock(cold_start=True, n_agents=N, version=0).world.backend == "torch"
    )  # not marked
    assert [args[-3:-1] for args, _ in starts.calls] == [["0", "float32"]]


def test_a_marker_without_a_numba_build_for_this_cpu_reads_as_cold(cold, monkeypatch):
    _mark_warm(monkeypatch)
    monkeypatch.setattr(_warm, "ready", lambda dispatchers: False)  # a cache from elsewhere
    assert BatchedFlock(cold_start=True, n_agents=N).world.backend == "torch"


def test_the_marker_key_changes_with_the_sources(monkeypatch):
    before = _warm.key(1, "float32")
    monkeypatch.setattr(_warm, "_source_hash", lambda: "edited")
    assert _warm.key(1, "float32") != before
    assert _warm.key(1, "float32") != _warm.key(1, "float64") != _warm.key(0, "float64")


def test_torch_mode_starts_no_warm_up(cold, monkeypatch):
    _, starts = cold
    monkeypatch.setenv(_warm.ENV_VAR, "torch")
    assert BatchedFlock(cold_start=True, n_agents=N).world.backend == "torch"
    assert starts.calls == []


def test_compile_mode_and_an_explicit_numba_compile_in_the_foreground(cold, monkeypatch):
    _, starts = cold
    assert BatchedFlock(cold_start=True, n_agents=N, backend="numba").world.backend == "numba"
    monkeypatch.setenv(_warm.ENV_VAR, "compile")
    assert BatchedFlock(cold_start=True, n_agents=N).world.backend == "numba"
    assert starts.calls == []


def test_an_explicit_torch_backend_and_other_devices_start_no_warm_up(cold):
    _, starts = cold
    assert BatchedFlock(cold_start=True, n_agents=N, backend="torch").world.backend == "torch"
    assert _warm.auto_backend("auto", torch.device("meta"), 1, torch.float32, 1) == "auto"
    assert starts.calls == []


def test_an_unknown_mode_is_refused(monkeypatch):
    monkeypatch.setenv(_warm.ENV_VAR, "later")
    with pytest.raises(ValueError, match="FLOCKZOO_COLD_START='later' is not one of"):
        BatchedFlock(cold_start=True, n_agents=N)


def test_no_warm_up_starts_while_another_holds_the_lock(cold):
    _, starts = cold
    with _warm.warm_up_lock() as held:
        assert held
        with _warm.warm_up_lock() as second:  # another open file: flock refuses it
            assert not second
        assert not _warm.launch(1, "float32")
    assert starts.calls == []
    assert _warm.launch(1, "float32")  # released with the block


def test_a_started_warm_up_exits_at_once_while_another_holds_the_lock(tmp_path, monkeypatch):
    """The background process takes the lock before it imports flockzoo: one that finds it
    held (workers of a pool started together) exits 0 without importing anything heavy."""
    folder = tmp_path
    monkeypatch.setattr(_warm, "cache_dir", lambda: folder)
    with _warm.warm_up_lock() as held:
        assert held
        out = subprocess.run(
            [sys.executable, "-c", _warm._CHILD, "1", "float32", str(folder / _warm.LOCK_NAME)],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
        )
    assert out.returncode == 0, out.stderr
    assert out.stdout == out.stderr == ""


def test_an_unwritable_cache_folder_starts_nothing_and_breaks_nothing(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(_warm, "cache_dir", lambda: blocker / "cache")  # cannot be created
    monkeypatch.delenv(_warm.ENV_VAR, raising=False)
    starts = _Starts()
    monkeypatch.setattr(_warm.subprocess, "Popen", starts)
    with _warm.warm_up_lock() as held:
        assert not held
    assert not _warm.launch(1, "float32")
    assert BatchedFlock(cold_start=True, n_agents=N).world.backend == "torch"
    assert starts.calls == []


def test_a_failed_warm_up_is_not_started_again(cold):
    _, starts = cold
    failed = _warm.marker(1, "float32", ".failed")
    assert failed is not None
    failed.write_text("Traceback ...")
    assert not _warm.launch(1, "float32")
    assert starts.calls == []


def test_a_batch_of_several_worlds_compiles_in_the_foreground(cold):
    _, starts = cold
    assert BatchedFlock(num_envs=2, n_agents=N, cold_start=True).world.backend == "numba"
    assert starts.calls == []


def _episode(core: BatchedFlock, seed: int, steps: int = 15) -> list[torch.Tensor]:
    """Observations, rewards and infos of one seeded episode under fixed actions."""
    out = [core.reset(seed=seed)]
    action = torch.linspace(-1.0, 1.0, 2 * N).reshape(1, N, 2)
    for _ in range(steps):
        result = core.step(action)
        out += [result.obs, result.reward, result.info_table]
    return out


def test_a_one_world_env_moves_to_numba_at_its_first_reset_after_the_warm_up(cold, monkeypatch):
    """Once the marker is there, the next reset moves the world to numba, and the episode it
    starts is the one a numba world gives for that seed, bit for bit."""
    core = BatchedFlock(cold_start=True, n_agents=N)
    _episode(core, seed=1)
    assert core.world.backend == "torch"
    core.step(torch.zeros((1, N, 2)))  # mid-episode: no move, even once warm
    _mark_warm(monkeypatch)
    core.step(torch.zeros((1, N, 2)))
    assert core.world.backend == "torch"
    moved = _episode(core, seed=2)
    assert core.world.backend == "numba"
    fresh = _episode(BatchedFlock(cold_start=True, n_agents=N, backend="numba"), seed=2)
    for a, b in zip(moved, fresh, strict=True):
        assert torch.equal(a, b)


def test_the_pettingzoo_env_reports_the_move(cold, monkeypatch):
    env = flockzoo.parallel_env(n_agents=N)
    env.reset(seed=0)
    assert env.backend == "torch"
    _mark_warm(monkeypatch)
    assert env.backend == "torch"
    observations, _ = env.reset(seed=0)
    assert env.backend == "numba"
    for _ in range(3):
        observations, *_ = env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
    assert all(np.isfinite(o).all() for o in observations.values())


def test_a_copy_keeps_its_backend_until_its_own_reset(cold, monkeypatch):
    """A pickled one-world env started on torch steps as its original does; it moves to numba
    at its own first reset once warm, as the original would."""
    core = BatchedFlock(cold_start=True, n_agents=N, seed=3)
    core.reset()
    copy = pickle.loads(pickle.dumps(core))
    assert copy.world.backend == "torch"
    action = torch.full((1, N, 2), 0.5)
    for _ in range(3):
        a, b = core.step(action), copy.step(action)
        assert torch.equal(a.obs, b.obs) and torch.equal(a.reward, b.reward)
    _mark_warm(monkeypatch)
    copy.reset(seed=4)
    assert copy.world.backend == "numba" and core.world.backend == "torch"


def test_without_cold_start_auto_compiles_so_long_jobs_repeat_whatever_the_cache(cold):
    """Training, evaluation and the benchmark build their cores without `cold_start`: on a
    cold cache they still run numba (compiling in the foreground), so a seed gives the same
    episodes on a fresh machine as on a warm one; only the PettingZoo env steps on torch."""
    _, starts = cold
    assert BatchedFlock(n_agents=N).world.backend == "numba"  # what FlockingEnv builds
    assert not starts.calls
    assert flockzoo.parallel_env(n_agents=N).backend == "torch"
