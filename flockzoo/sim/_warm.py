"""What `backend="auto"` means on the CPU: the numba kernels when their cache is warm; for a
one-world env on a cold cache, the compile-free torch step until a background process has
filled the cache.

Why: in a process whose numba cache is empty (a fresh CI runner, a new container) the first
reset and steps compile the kernels for seconds (docs/performance.md, "Cold start"), where the
torch step compiles nothing and is as correct (the tests hold the two backends to one
tolerance). So a one-world env (the PettingZoo env, a TorchRL env of one world) runs torch on
a cold cache and starts one detached, low-priority process that compiles the kernels into the
cache (`flockzoo.coldstart.background_main`); at its first reset after that process finished,
the env moves to numba (`BatchedFlock._numba_once_warm`), and a later process finds the cache
warm and runs numba from the start. Each episode runs on one backend: a world never moves
between backends, whose steps agree only to about 1e-6, mid-episode.

Not for a batch of several worlds: the torch step costs hundreds of times numba's there
(docs/performance.md), so a few steps repay the compilation, and a batch seldom resets every
world at once, the moment a move could happen. A batch compiles in the foreground, as
`backend="numba"` does.

How warm is told without compiling: the warm-up, after it ran every kernel a task version
uses (one world and a batch, small and large, serial and parallel builds), writes a marker
file beside numba's cache files, named by a key of the task version, the state dtype,
numba's and Python's versions and a hash of flockzoo's sources (another release or an edited
source reads as cold). numba's own index of the fused step must also hold a build for this CPU
(`flockzoo.sim._jit.ready`), so a cache folder restored from another kind of machine reads
as cold too. A configuration that calls a kernel the warm-up did not run compiles it in the
foreground, as any numba call does.

`FLOCKZOO_COLD_START` picks what a cold cache does for one world:

- `background` (the default): torch now, the cache filled in a background process;
- `torch`: torch now, no background process (fill the cache with `python -m
  flockzoo.coldstart` where it suits);
- `compile`: numba always, compiling in the foreground as an explicit `backend="numba"` does.
  The test suite runs so, so that `"auto"` is the same backend whatever the cache holds.

The background process never runs twice at once (an exclusive `flock` on a lock file beside
the marker, tried before it is started and taken first thing by it), runs at `os.nice(19)`,
and is not started where the cache folder is not writable or `fcntl` is missing (Windows),
nor again for a key whose warm-up failed (its `.failed` file and the log name the error).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numba
import torch

from flockzoo.sim._jit import ready

MODES = ("background", "torch", "compile")
ENV_VAR = "FLOCKZOO_COLD_START"
LOCK_NAME = "flockzoo-warm.lock"
LOG_NAME = "flockzoo-warm.log"

_CHILD = """
import fcntl, os, sys
os.nice(19)
lock = os.open(sys.argv[3], os.O_RDWR | os.O_CREAT, 0o644)
try:
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
except OSError:
    sys.exit(0)
from flockzoo.coldstart import background_main
background_main(sys.argv[1:3], locked=True)
"""
"""The background process, `[version, dtype, lock file]`: lowered in priority and holding the
lock before anything heavy is imported, so that processes that start at once (a worker pool)
leave one warm-up running and the others exit within milliseconds."""

_launched: set[str] = set()
"""Keys whose warm-up this process has started (one start per key and process)."""

_children: list[subprocess.Popen] = []
"""The warm-ups started here, kept so that a running one is never garbage-collected (which
would warn) while this process lives."""


def mode() -> str:
    """`FLOCKZOO_COLD_START` (module docstring); unset or empty is `background`."""
    value = os.environ.get(ENV_VAR) or "background"
    if value not in MODES:
        raise ValueError(f"{ENV_VAR}={value!r} is not one of {MODES}")
    return value


@functools.cache
def _source_hash() -> str:
    """sha256 of flockzoo's Python sources (paths and contents), once per process."""
    package = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def key(version: int, dtype: str) -> str:
    """The marker's name part for task `version` with state `dtype` ("float32", "float64")."""
    parts = (numba.__version__, sys.version, _source_hash())
    digest = hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]
    return f"v{version}-{dtype}-{digest}"


def _fused_step(version: int) -> Any:
    """The fused one-world step dispatcher of `version`: the kernel whose numba index stands
    for the cache's CPU (it is imported by every env)."""
    from flockzoo.sim import _step_kernel

    return _step_kernel.step_serial_v1 if version == 1 else _step_kernel.step_serial


def cache_dir() -> Path | None:
    """The folder numba caches flockzoo's simulation kernels in (`NUMBA_CACHE_DIR`'s subfolder
    for them, or `flockzoo/sim/__pycache__`), or None if numba's cache layout is unknown."""
    try:  # numba's private cache locator: any surprise reads as "no cache folder"
        return Path(_fused_step(1)._cache._cache_path)
    except Exception:
        return None


def marker(version: int, dtype: str, suffix: str = ".json") -> Path | None:
    """The marker file of a finished warm-up (`suffix` ".failed": of a failed one)."""
    directory = cache_dir()
    return None if directory is None else directory / f"flockzoo-warm-{key(version, dtype)}{suffix}"


def is_warm(version: int, dtype: str) -> bool:
    """Whether the cache holds what a finished warm-up of (`version`, `dtype`) wrote, for this
    CPU: `"auto"` then runs numba without compiling."""
    path = marker(version, dtype)
    return path is not None and path.is_file() and ready((_fused_step(version),))


@contextlib.contextmanager
def warm_up_lock() -> Iterator[bool]:
    """Hold the warm-up lock while the block runs: yields True if it was free, False if
    another process holds it or it cannot be taken (read-only folder, no `fcntl`)."""
    directory = cache_dir()
    try:
        import fcntl

        if directory is None:
            raise OSError("numba's cache folder is unknown")
        fd = os.open(directory / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):
        yield False
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            yield False
            return
        yield True
    finally:
        os.close(fd)  # closing releases the lock


def launch(version: int, dtype: str) -> bool:
    """Start the background warm-up of (`version`, `dtype`) unless it would be redundant or
    cannot write: started by this process already, running elsewhere (the lock is held), failed
    before, or the cache folder is not writable. Returns whether it was started."""
    name = key(version, dtype)
    directory = cache_dir()
    failed = marker(version, dtype, ".failed")
    if name in _launched or directory is None or failed is None or failed.exists():
        return False
    if not os.access(directory, os.W_OK):
        return False
    with warm_up_lock() as free:
        if not free:
            return False
    try:
        with open(directory / LOG_NAME, "w") as log:
            child = subprocess.Popen(
                [sys.executable, "-c", _CHILD, str(version), dtype, str(directory / LOCK_NAME)],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # not stopped with the parent's terminal group
                close_fds=True,
                env={**os.environ, ENV_VAR: "compile"},
            )
    except OSError:
        return False
    _children.append(child)
    _launched.add(name)
    return True


def auto_backend(
    backend: str, device: torch.device, version: int, dtype: torch.dtype, num_worlds: int
) -> str:
    """`backend`, with `"auto"` on the CPU resolved by the cache's state (module docstring):
    `"numba"` if warm, for a batch of several worlds, or in `compile` mode; else `"torch"`,
    starting the background warm-up in `background` mode. Other names and devices are
    returned as they are."""
    if backend != "auto" or device.type != "cpu":
        return backend
    current = mode()
    name = dtype_name(dtype)
    if current == "compile" or num_worlds > 1 or is_warm(version, name):
        return "numba"
    if current == "background":
        launch(version, name)
    return "torch"


def dtype_name(dtype: torch.dtype) -> str:
    """ "float32" for `torch.float32`: the dtype as the markers and the warm-up name it."""
    return str(dtype).removeprefix("torch.")
