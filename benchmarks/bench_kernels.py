"""CPU time of the batched step's compiled kernels on one thread (`bench_kernels.py`).

Why: `bench_env.py` times whole steps against the peers; this one says where a step's time goes
and, with ``--against REV``, how a kernel change compares with the kernels of another git
revision, in the same process on the same state (the way docs/performance.md's before/after
tables were made).

State: the ``open`` scenario after 100 steps of random actions (seed 0), float32, for each
(n, B) in ``--cases``. Each kernel is timed with ``time.thread_time`` (CPU time of this thread,
so other processes' load does not count), serial builds, old and new interleaved round by
round; reported as median (best) over ``--rounds`` rounds of 2 calls.

Usage::

    python benchmarks/bench_kernels.py                       # current kernels only
    python benchmarks/bench_kernels.py --against HEAD~3      # before / after, same state
    python benchmarks/bench_kernels.py --cases 100x64 9x1024 --rounds 30
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numba
import numpy as np
import torch

from flockzoo.batched import BatchedFlock
from flockzoo.sim import _dynamics_kernels, _lidar_kernels
from flockzoo.sim.lidar import GRID_MIN_ROBOTS, GRID_OCCUPANCY, beam_table

ROOT = Path(__file__).resolve().parent.parent
KERNELS = {
    "lidar": "flockzoo/sim/_lidar_kernels.py",
    "dynamics": "flockzoo/sim/_dynamics_kernels.py",
}


def git_show(rev: str, path: str) -> str:
    """The text of `path` at git revision `rev`."""
    return subprocess.run(
        ["git", "show", f"{rev}:{path}"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout


def grid_min_at(rev: str) -> int:
    """`GRID_MIN_ROBOTS` of revision `rev`'s LiDAR: the grid threshold its kernels were
    dispatched with (64 before 2026-12-21, 256 since)."""
    found = re.search(r"^GRID_MIN_ROBOTS = (\d+)", git_show(rev, "flockzoo/sim/lidar.py"), re.M)
    if found is None:
        raise ValueError(
            f"no GRID_MIN_ROBOTS in flockzoo/sim/lidar.py at {rev}; pass --old-grid-min"
        )
    return int(found.group(1))


def kernels_at(rev: str, workdir: Path) -> dict[str, ModuleType]:
    """The kernel modules of git revision `rev`, imported under private names (compiled
    without numba's disk cache, so nothing is written beside them)."""
    modules = {}
    for name, path in KERNELS.items():
        source = git_show(rev, path).replace("cache=True", "cache=False")
        file = workdir / f"old_{name}_kernels.py"
        file.write_text(source)
        spec = importlib.util.spec_from_file_location(file.stem, file)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        modules[name] = module
    return modules


def state(n: int, b: int) -> BatchedFlock:
    env = BatchedFlock(num_envs=b, n_agents=n, scenario="open", seed=0, max_cycles=10**9)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(100):
        env.step(torch.rand(b, n, 2, generator=gen) * 2 - 1)
    return env


def dynamics_serial(module: ModuleType) -> Callable[..., object]:
    """The serial dynamics kernel of a `_dynamics_kernels` module: `step_serial`, named
    `_step_serial` before 2026-12-22 (older revisions, --against)."""
    kernel = getattr(module, "step_serial", None)
    return kernel if kernel is not None else module._step_serial


def calls(env: BatchedFlock, lidar: ModuleType, dynamics: ModuleType, grid_min: int) -> dict:
    """{kernel: zero-argument call} on env's current state."""
    world = env.world
    pos, theta = (np.ascontiguousarray(x) for x in world.arrays()[:2])
    segments = world._segments_np
    spec = world.lidar_spec
    cos_tab, sin_tab = beam_table(spec.n_beams)
    out = np.empty((*theta.shape, spec.n_beams), dtype=pos.dtype)
    rng = np.random.default_rng(0)
    action = rng.uniform(-1, 1, pos.shape).astype(pos.dtype)
    u = rng.uniform(0, 1, theta.shape).astype(pos.dtype)
    step_out = [np.empty_like(pos), *(np.empty_like(theta) for _ in range(3))]
    step_out += [np.empty(theta.shape, dtype=np.bool_) for _ in range(2)]
    lidar_args = (pos, theta, segments, spec.radius, spec.range_min, spec.range_max)
    return {
        "lidar": lambda: lidar.lidar_serial(
            *lidar_args, cos_tab, sin_tab, out, grid_min, GRID_OCCUPANCY
        ),
        "dynamics": lambda: dynamics_serial(dynamics)(
            pos, theta, action, u, segments, world._params_values, *step_out
        ),
    }


def time_rounds(fns: list[Callable[[], object]], rounds: int) -> list[tuple[float, float]]:
    """(median, best) ms per call of each fn, interleaved round by round."""
    for fn in fns:
        fn()  # compile / load
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(rounds):
        for record, fn in zip(times, fns, strict=True):
            start = time.thread_time()
            fn()
            fn()
            record.append((time.thread_time() - start) / 2)
    return [(1e3 * float(np.median(t)), 1e3 * min(t)) for t in times]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", default=["100x64", "200x16", "400x4", "9x1024"])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--against", help="git revision whose kernels to time beside these")
    parser.add_argument(
        "--old-grid-min",
        type=int,
        help="the old LiDAR's grid threshold (default: GRID_MIN_ROBOTS of --against)",
    )
    args = parser.parse_args(argv)
    numba.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        old = kernels_at(args.against, Path(tmp)) if args.against else None
        old_grid_min = args.old_grid_min
        if args.against and old_grid_min is None:
            old_grid_min = grid_min_at(args.against)
        print(f"CPU time of one thread, ms, median (best) of {args.rounds} rounds x 2 calls")
        for case in args.cases:
            n, b = (int(x) for x in case.split("x"))
            env = state(n, b)
            new = calls(env, _lidar_kernels, _dynamics_kernels, GRID_MIN_ROBOTS)
            if old is None:
                results = time_rounds(list(new.values()), args.rounds)
                text = "  ".join(
                    f"{k} {m:.2f} ({best:.2f})" for k, (m, best) in zip(new, results, strict=True)
                )
                print(f"n={n} B={b}: {text}")
                continue
            before = calls(env, old["lidar"], old["dynamics"], old_grid_min)
            fns = [f for k in new for f in (before[k], new[k])]
            results = time_rounds(fns, args.rounds)
            parts = []
            for i, k in enumerate(new):
                (m0, b0), (m1, b1) = results[2 * i], results[2 * i + 1]
                parts.append(
                    f"{k} {m0:.2f} ({b0:.2f}) -> {m1:.2f} ({b1:.2f}) {100 * (m1 / m0 - 1):+.0f}%"
                )
            print(f"n={n} B={b}: " + ";  ".join(parts))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
