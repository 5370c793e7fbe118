"""Cold start: fill numba's on-disk cache ahead of time, and tell whether a kernel is ready.

Why: the numba kernels of one step (dynamics, LiDAR, task, metrics) are compiled on their
first call in a process whose numba cache is empty (a fresh CI runner, a new container), and
that first call blocks until they are built (docs/performance.md, "Cold start"). Two
answers, both explicit, so that a seeded run never depends on how warm the cache is:

- `backend="torch"` on the CPU calls no numba kernel on reset, step, observation, `state()`
  or infos (the flock metrics take their numpy twins, below): nothing compiles;
- `python -m flockzoo.coldstart` (or `warm_cache()`) compiles the default kernels into the
  cache in the foreground, with a progress line per configuration, so a CI pipeline can run
  it once in a cached setup step (cache the folder `NUMBA_CACHE_DIR` names) and every later
  process loads them in a fraction of a second.

Not done on purpose: moving a live world from torch to numba once a background build is
done. torch and numba steps agree only to about 1e-6 and trajectories diverge from there, so
a seeded run would depend on when the build finished.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import TextIO

from flockzoo.sim._jit import ready

__all__ = ["main", "ready", "warm_cache"]


def _warm_one(version: int, num_envs: int, steps: int) -> None:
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
        env = parallel_env(backend="numba")
        env.reset(seed=0)
        for _ in range(steps):
            env.step({agent: np.zeros(2, dtype=np.float32) for agent in env.agents})
            env.state()
        pos = env.core.world.pos
    else:
        core = BatchedFlock(num_envs=num_envs, backend="numba", version=version)
        core.reset(seed=0)
        for _ in range(steps):
            core.step(torch.zeros((num_envs, core.n_agents, 2)))
        core.info_now()
        pos = core.world.pos
    # the Python-level metric kernels (the step kernels hold their own copies)
    points = pos.detach().double().numpy()
    metrics.hull_areas(points)
    metrics.min_distances(points)


def warm_cache(
    versions: Sequence[int] = (1,),
    num_envs: Sequence[int] = (1,),
    steps: int = 2,
    out: TextIO | None = None,
) -> dict[str, float]:
    """Compile the kernels of each (version, num_envs) configuration into numba's cache, in
    the foreground, printing one progress line per configuration to `out` (stderr).

    The default, task version 1 with one world, is what `flockzoo.parallel_env()` runs.

    Returns:
        Seconds taken per configuration, keyed `"flock_v{version}, num_envs={n}"`.
    """
    out = sys.stderr if out is None else out
    where = os.environ.get("NUMBA_CACHE_DIR") or "numba's default cache (next to the sources)"
    timings: dict[str, float] = {}
    for version in versions:
        for n in num_envs:
            label = f"flock_v{version}, num_envs={n}"
            print(f"flockzoo: compiling {label} into {where} ...", end="", file=out, flush=True)
            start = time.perf_counter()
            _warm_one(version, n, steps)
            timings[label] = time.perf_counter() - start
            print(f" {timings[label]:.1f} s", file=out, flush=True)
    return timings


def main(argv: Sequence[str] | None = None) -> None:
    """`python -m flockzoo.coldstart [--versions 0 1] [--num-envs 1 16]`."""
    parser = argparse.ArgumentParser(
        prog="python -m flockzoo.coldstart",
        description="Compile flockzoo's numba kernels into the cache (NUMBA_CACHE_DIR).",
    )
    parser.add_argument("--versions", type=int, nargs="+", default=[1], help="task versions")
    parser.add_argument(
        "--num-envs", type=int, nargs="+", default=[1], help="worlds per batch (1: PettingZoo)"
    )
    args = parser.parse_args(argv)
    warm_cache(args.versions, args.num_envs)


if __name__ == "__main__":
    main()
