"""Cold start: run on the torch backend while the compiled kernels are built in the background.

Why: the numba kernels of one step (dynamics, LiDAR, task, metrics) take 15-20 s to compile
in a process whose numba cache is empty (a fresh CI runner, a new container), and a
`cache=True` kernel's first call blocks until it is built. The torch backend computes the same
step with no compilation. So `backend="auto"` on the CPU, when the kernels a world needs are
not in the numba cache yet, starts on the torch backend and hands a copy of the world to a
background process (`python -m flockzoo.coldstart FILE`), which steps it on the numba backend
once: that compiles exactly the kernels (and signatures) this world uses and writes them to
the numba cache. When that process has finished, the world moves to the numba backend at its
next `step` or `reset`, loading the kernels from the cache (a fraction of a second); later
processes find them cached and use numba from the start.

What a user sees: the same observations, rewards and episode ends to within the tolerance of
the compiled step against the torch step (`tests/test_batched.py`), not bit for bit, for the
steps taken before the move. A run that must not depend on the cache's state names its
backend (`backend="numba"` compiles in the foreground as before; `backend="torch"` never
moves). The flock metrics (`flockzoo.metrics`) take their numpy twins while their kernels
are not compiled; those give the compiled results bit for bit.

Tried first: compiling with numba's optimisation off (`NUMBA_OPT=0`) does not shorten the
build (most of it is numba's own typing and lowering, not LLVM's passes); a numba cache
shipped with the package is keyed by the source files' modification times and by the
CPU model, so it would miss on most installs.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from typing import Any

COMPILE_ENV = "FLOCKZOO_COMPILE"
"""Set (to "1") in the background process: there every kernel compiles, none is skipped."""

_RECHECK_S = 5.0
"""How often a world whose background build is not its own (a copy, an unpickled world)
looks at the numba cache again [s]."""

_ready: set[int] = set()
"""ids of the dispatchers known to be compiled or cached in this process (they stay so)."""


def compile_everything() -> bool:
    """True in the background build process (`COMPILE_ENV`)."""
    return os.environ.get(COMPILE_ENV) == "1"


def _cached(dispatcher: Any) -> bool:
    """Whether numba's cache holds a build of `dispatcher` for this CPU and this source (its
    index file is read: numba discards an index whose source file changed)."""
    cache = getattr(dispatcher, "_cache", None)
    cache_file = getattr(cache, "_cache_file", None)
    if cache_file is None:
        return False
    try:
        index = cache_file._load_index()
    except OSError:
        return False
    magic = dispatcher.targetctx.codegen().magic_tuple()
    return any(key[1] == magic for key in index)


def ready(dispatchers: Iterable[Any]) -> bool:
    """Whether every numba dispatcher in `dispatchers` can run without compiling: it is
    compiled in this process, or its cache holds a build for this CPU (or this is the
    background build process, where everything is compiled on purpose)."""
    for dispatcher in dispatchers:
        if id(dispatcher) in _ready:
            continue
        if not (dispatcher.overloads or _cached(dispatcher)):
            return compile_everything()
        _ready.add(id(dispatcher))
    return True


class Build:
    """The background build of one world's kernels (module docstring).

    `done(kernels)` says whether the kernels are ready; it polls the process this object
    started, or, for a copy (the process does not travel with it), looks at the cache every
    few seconds.
    """

    def __init__(self, world: object) -> None:
        self._process: subprocess.Popen[bytes] | None = None
        self._next_check = 0.0
        fd, path = tempfile.mkstemp(prefix="flockzoo-build-", suffix=".pkl")
        with os.fdopen(fd, "wb") as file:
            pickle.dump(world, file)
        env = {**os.environ, COMPILE_ENV: "1"}
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-m", "flockzoo.coldstart", path],
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,  # a Ctrl-C of the parent does not cut a cache write
            )
        except OSError:
            os.unlink(path)

    def done(self, kernels: Iterable[Any]) -> bool:
        """Whether `kernels` (and the rest of the world's) can now run without compiling."""
        process = self._process
        if process is not None:
            if process.poll() is None:
                return False
            self._process = None
            # a failed build (or one killed) leaves them to compile in the foreground
            return True
        now = time.monotonic()
        if now < self._next_check:
            return False
        self._next_check = now + _RECHECK_S
        return ready(kernels)

    def __getstate__(self) -> dict[str, Any]:
        return {"_process": None, "_next_check": 0.0}


def _build(path: str) -> None:
    """The background process: step the pickled world on the numba backend (every path its
    steps can take: the one-call PettingZoo step and the tensor step)."""
    import numpy as np
    import torch

    try:
        os.nice(10)  # the foreground process keeps the CPU first
    except OSError:  # pragma: no cover - not allowed to lower its priority: no matter
        pass
    with open(path, "rb") as file:
        core = pickle.load(file)
    os.unlink(path)
    core.use_compiled()
    core.reset(seed=0)
    action = np.zeros((core.num_envs, core.n_agents, 2), dtype=core.world.numpy_dtype)
    if core.num_envs == 1:
        core._step_arrays(action)
    core.step(torch.from_numpy(action))
    core.info_now()


if __name__ == "__main__":
    _build(sys.argv[1])
