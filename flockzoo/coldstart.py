"""Cold start: fill numba's on-disk cache with the kernels of a task version, in the foreground
or in a background process.

Why: the numba kernels of one step (dynamics, LiDAR, task, metrics) are compiled on their
first call in a process whose numba cache is empty (a fresh CI runner, a new container), and
that call blocks until they are built (docs/performance.md, "Cold start"). So:

- `backend="auto"` (the default) runs the compile-free torch step while the cache does not
  hold a task version's kernels, and starts `background_main` in a detached, low-priority
  process that fills it; a later process finds the cache warm and runs the compiled kernels
  (`flockzoo.sim._warm` says how warm is told, and how `FLOCKZOO_COLD_START` changes this);
- `python -m flockzoo.coldstart` (or `warm_cache()`) fills the cache in the foreground, with
  a progress line per task version, so that a CI pipeline can run it once in a cached setup
  step (cache the folder `NUMBA_CACHE_DIR` names) and run numba from its first test on;
- `backend="torch"` on the CPU calls no numba kernel on reset, step, observation, `state()`
  or infos (the flock metrics take their numpy twins): nothing compiles, whatever the cache.

Not done on purpose: moving a live world from torch to numba once a background build is
done. torch and numba steps agree only to about 1e-6 and trajectories diverge from there, so
a seeded episode would depend on when the build finished; the choice is made once per env.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from typing import TextIO

from flockzoo.sim import _warm
from flockzoo.sim._jit import ready

__all__ = ["background_main", "main", "ready", "warm_cache", "warm_kernels"]

WARM_RUNS: tuple[tuple[int, int, bool], ...] = (
    (1, 9, False),
    (2, 9, False),
    (1, 100, True),
    (64, 100, True),
)
"""What a warm-up runs, as (num_envs, n_agents, parallel): the PettingZoo env (one world) and a
batch, small (the fused one-world step, the serial builds) and large enough for the parallel
builds (LiDAR, task step), which run with every core reported free, as a process with the
machine to itself would run them. Together they call every kernel the default configuration of
a task version calls, at any population and batch size."""


def _warm_one(
    version: int, num_envs: int, steps: int, n_agents: int = 9, dtype: str = "float32"
) -> None:
    """Run one configuration on the numba backend: reset, `steps` steps, `state()` and infos,
    which calls (so compiles, or loads) every kernel that configuration's steps use.

    num_envs 1 is the PettingZoo env (its one-call step); more is the batched tensor step
    that the TorchRL env runs.
    """
    import numpy as np
    import torch

    from flockzoo import metrics
    from flockzoo.batched import BatchedFlock
    from flockzoo.envs.versions import module_functions

    if num_envs == 1:
        parallel_env, _, _ = module_functions(version)
        env = parallel_env(n_agents=n_agents, backend="numba", dtype=dtype)
        env.reset(seed=0)
        for _ in range(steps):
            env.step({agent: np.zeros(2, dtype=np.float32) for agent in env.agents})
            env.state()
        pos = env.core.world.pos
    else:
        core = BatchedFlock(
            num_envs=num_envs, n_agents=n_agents, backend="numba", version=version, dtype=dtype
        )
        core.reset(seed=0)
        for _ in range(steps):
            core.step(torch.zeros((num_envs, core.n_agents, 2)))
        core.info_now()
        pos = core.world.pos
    # the Python-level metric kernels (the step kernels hold their own copies)
    points = pos.detach().double().numpy()
    metrics.hull_areas(points)
    metrics.min_distances(points)


@contextlib.contextmanager
def _cores_free(parallel: bool) -> Iterator[None]:
    """Report every allowed core free (`parallel`) or one, so that the kernels' dispatchers
    pick their parallel or their serial builds whatever else the machine runs."""
    from flockzoo.sim import _parallel

    saved = _parallel.free_cores
    cores = float(os.cpu_count() or 1) if parallel else 1.0  # capped at numba's threads
    _parallel.free_cores = lambda: cores
    try:
        yield
    finally:
        _parallel.free_cores = saved


def warm_kernels(version: int = 1, dtype: str = "float32", steps: int = 2) -> None:
    """Run every configuration of `WARM_RUNS` of task `version` with state `dtype` on numba,
    then write the marker that tells `backend="auto"` the cache is warm (`flockzoo.sim._warm`).
    """
    for num_envs, n_agents, parallel in WARM_RUNS:
        with _cores_free(parallel):
            _warm_one(version, num_envs, steps, n_agents, dtype)
    _write(_warm.marker(version, dtype), json.dumps({"version": version, "dtype": dtype}))


def _write(path: os.PathLike[str] | None, text: str) -> None:
    """Write `text` to `path` through a renamed temporary file (a reader never sees half)."""
    if path is None:  # numba's cache layout is unknown: nothing can be marked
        return
    temporary = f"{os.fspath(path)}.{os.getpid()}.tmp"
    with open(temporary, "w") as file:
        file.write(text)
    os.replace(temporary, path)


def warm_cache(
    versions: Sequence[int] = (1,),
    dtypes: Sequence[str] = ("float32",),
    steps: int = 2,
    out: TextIO | None = None,
) -> dict[str, float]:
    """Compile the kernels of each task version and state dtype into numba's cache, in the
    foreground ([`warm_kernels`][flockzoo.coldstart.warm_kernels]), printing one progress line
    per pair to `out` (stderr).

    The default, task version 1 in float32, is what `flockzoo.parallel_env()` runs.

    Returns:
        Seconds taken per pair, keyed `"flock_v{version}, {dtype}"`.
    """
    out = sys.stderr if out is None else out
    where = _warm.cache_dir() or "numba's cache"
    timings: dict[str, float] = {}
    for version in versions:
        for dtype in dtypes:
            label = f"flock_v{version}, {dtype}"
            print(f"flockzoo: compiling {label} into {where} ...", end="", file=out, flush=True)
            start = time.perf_counter()
            warm_kernels(version, dtype, steps)
            timings[label] = time.perf_counter() - start
            print(f" {timings[label]:.1f} s", file=out, flush=True)
    return timings


def background_main(argv: Sequence[str], locked: bool = False) -> None:
    """The background warm-up `backend="auto"` starts: `[version, dtype]`. Takes the warm-up
    lock (unless the caller holds it: `locked`) or returns (one runs elsewhere), returns if the
    cache is warm already, and otherwise runs [`warm_kernels`][flockzoo.coldstart.warm_kernels];
    a failure leaves a `.failed` file with the traceback, so that later processes do not start
    it again."""
    version, dtype = int(argv[0]), str(argv[1])
    with contextlib.nullcontext(True) if locked else _warm.warm_up_lock() as free:
        if not free or _warm.is_warm(version, dtype):
            return
        start = time.perf_counter()
        try:
            warm_kernels(version, dtype)
        except Exception:
            _write(_warm.marker(version, dtype, ".failed"), traceback.format_exc())
            raise
        print(
            f"flockzoo: flock_v{version}, {dtype} compiled in {time.perf_counter() - start:.1f} s"
        )


def main(argv: Sequence[str] | None = None) -> None:
    """`python -m flockzoo.coldstart [--versions 0 1] [--dtypes float32 float64]`."""
    parser = argparse.ArgumentParser(
        prog="python -m flockzoo.coldstart",
        description="Compile flockzoo's numba kernels into the cache (NUMBA_CACHE_DIR).",
    )
    parser.add_argument("--versions", type=int, nargs="+", default=[1], help="task versions")
    parser.add_argument(
        "--dtypes",
        nargs="+",
        default=["float32"],
        choices=["float32", "float64"],
        help="state precisions",
    )
    args = parser.parse_args(argv)
    warm_cache(args.versions, args.dtypes)


if __name__ == "__main__":
    main()
