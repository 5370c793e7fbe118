"""Time the LiDAR backends on a realistic flock: ``python benchmarks/bench_lidar.py``.

World: a 20 m x 20 m box (4 walls) with 20 random obstacle edges; n robots on a jittered grid
of 0.5 m spacing at the box centre (a dense flock: most neighbours are within range); 36 beams,
range [0.12, 3.5] m, TurtleBot3 radius 0.105 m. Each configuration is timed as the median of
repeated calls after a warm-up call (which also triggers numba compilation or cache loading).

Options: ``--repeats N`` (numba calls per configuration; torch uses fewer at large sizes),
``--threads T`` (numba and torch threads; default: all), ``--no-torch``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numba as nb
import numpy as np
import torch

from flockzoo.sim.lidar import PARALLEL_MIN_WORK, cast_lidar, lidar_numba

BOX = 20.0
SPACING = 0.5
RADIUS = 0.105
N_BEAMS = 36
RANGE_MIN, RANGE_MAX = 0.12, 3.5
CASES = ((9, 1), (100, 1), (100, 64))


def make_world(n: int, n_worlds: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """pos (B, n, 2) [m], theta (B, n) [rad], segments (24, 4) [m] of one benchmark world."""
    rng = np.random.default_rng(seed)
    k = math.ceil(math.sqrt(n))
    grid = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), -1).reshape(-1, 2)
    centre = BOX / 2 - SPACING * (k - 1) / 2
    base = centre + SPACING * grid[:n].astype(np.float64)
    # Jitter of +-0.1 m keeps centres >= 0.3 m > 2r apart.
    pos = base[None] + rng.uniform(-0.1, 0.1, size=(n_worlds, n, 2))
    theta = rng.uniform(-math.pi, math.pi, size=(n_worlds, n))
    walls = np.array(
        [[0, 0, BOX, 0], [BOX, 0, BOX, BOX], [BOX, BOX, 0, BOX], [0, BOX, 0, 0]], dtype=np.float64
    )
    mid = rng.uniform(1.0, BOX - 1.0, size=(20, 2))
    ang = rng.uniform(0, math.pi, size=20)
    half = rng.uniform(0.2, 1.0, size=(20, 1))
    d = half * np.stack([np.cos(ang), np.sin(ang)], -1)
    obstacles = np.concatenate([mid - d, mid + d], axis=1)
    return pos, theta, np.concatenate([walls, obstacles], axis=0)


def time_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median, best) wall time of ``fn()`` [ms] over ``repeats`` calls, after a warm-up call.

    The median is the figure to quote; a best far below it means other processes were
    competing for the CPU (the parallel kernel suffers most: it waits for its slowest thread).
    """
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def bench_case(
    n: int, n_worlds: int, repeats: int, with_torch: bool
) -> list[tuple[str, float, float]]:
    """[(backend, median ms, best ms per call)] for one (n, B): numba variants first, torch last, so
    torch's worker threads (which spin for a while after each op) never compete with numba's."""
    pos, theta, seg = make_world(n, n_worlds)
    out = np.empty((n_worlds, n, N_BEAMS))
    tp, tt, ts = (torch.from_numpy(x) for x in (pos, theta, seg))
    scan = (RADIUS, N_BEAMS, RANGE_MIN, RANGE_MAX)
    runs: list[tuple[str, Callable[[], object], int]] = [
        ("numba (auto)", lambda: lidar_numba(pos, theta, seg, *scan, out), repeats),
        ("numba serial", lambda: lidar_numba(pos, theta, seg, *scan, out, parallel=False), repeats),
        (
            "numba parallel",
            lambda: lidar_numba(pos, theta, seg, *scan, out, parallel=True),
            repeats,
        ),
        ("cast_lidar auto (cpu)", lambda: cast_lidar(tp, tt, ts, *scan), repeats),
    ]
    if with_torch:
        torch_repeats = max(3, repeats // (10 * n_worlds))
        runs.append(
            ("torch (cpu)", lambda: cast_lidar(tp, tt, ts, *scan, backend="torch"), torch_repeats)
        )
    return [(name, *time_ms(fn, reps)) for name, fn, reps in runs]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--no-torch", action="store_true")
    args = parser.parse_args()
    if args.threads is not None:
        nb.set_num_threads(args.threads)
        torch.set_num_threads(args.threads)
    print(
        f"numba threads {nb.get_num_threads()}, torch threads {torch.get_num_threads()}, "
        f"{N_BEAMS} beams, 24 segments, parallel kernel from B*n*(n+S) >= "
        f"{PARALLEL_MIN_WORK}"
    )
    print(f"{'backend':<22}{'n':>5}{'B':>5}{'median ms':>12}{'best ms':>10}{'robot-steps/s':>16}")
    for n, n_worlds in CASES:
        for name, ms, best in bench_case(n, n_worlds, args.repeats, not args.no_torch):
            print(
                f"{name:<22}{n:>5}{n_worlds:>5}{ms:>12.4f}{best:>10.4f}"
                f"{n * n_worlds / ms * 1e3:>16,.0f}"
            )


if __name__ == "__main__":
    main()
