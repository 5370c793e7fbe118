"""What flock_v1's navigation field costs on the step: flock_v1 against flock_v0, same run.

Usage::

    python benchmarks/bench_task_versions.py             # 11 interleaved repeats per case
    python benchmarks/bench_task_versions.py --quick     # 3 repeats of fewer steps

Cases: the PettingZoo env at n = 9 (one world, the one-call compiled step) and the batched
core at n = 100, B = 64, each as flock_v0 and flock_v1 on `corridor` with the same actions.
The repeats run round-robin over the four cases (`_timing`), so load from other processes
falls on both versions alike; the figure is the median seconds per step, and the ratio
v1 / v0 is the field's cost (the goal: at most 1.05). Field build times are reported by
`benchmarks/field_accuracy.py`.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from _timing import load_average, machine_info, median, set_threads, time_steps

from flockzoo import flock_v0, flock_v1
from flockzoo.batched import BatchedFlock


def _pettingzoo(module):
    env = module.parallel_env(9, "corridor", max_cycles=10**9)
    env.reset(seed=0)
    actions = {a: np.array([0.5, 0.1], dtype=np.float32) for a in env.agents}
    return lambda: env.step(actions)


def _batched(version: int):
    core = BatchedFlock(64, 100, "corridor", max_cycles=10**9, version=version)
    core.reset(seed=0)
    action = torch.full((64, 100, 2), 0.3)
    return lambda: core.step(action)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    set_threads(args.threads)
    repeats = 3 if args.quick else 11
    cases = {
        ("PettingZoo n=9", 0): (_pettingzoo(flock_v0), 200),
        ("PettingZoo n=9", 1): (_pettingzoo(flock_v1), 200),
        ("batched n=100 B=64", 0): (_batched(0), 10),
        ("batched n=100 B=64", 1): (_batched(1), 10),
    }
    if args.quick:
        cases = {k: (f, max(1, steps // 4)) for k, (f, steps) in cases.items()}
    times: dict[tuple[str, int], list[float]] = {k: [] for k in cases}
    for step, steps in cases.values():
        time_steps(step, steps, 1, warmup=5)
    for _ in range(repeats):
        for key, (step, steps) in cases.items():
            times[key] += time_steps(step, steps, 1, warmup=0)
    info = machine_info()
    print(f"{info.get('cpu', '')}; load average {load_average()}; {repeats} repeats, "
          f"{args.threads} torch thread(s)")  # fmt: skip
    print("| case | flock_v0 | flock_v1 | v1 / v0 |\n|---|---:|---:|---:|")
    for name in dict.fromkeys(k[0] for k in cases):
        v0, v1 = median(times[(name, 0)]), median(times[(name, 1)])
        print(f"| {name} | {v0 * 1e6:,.1f} us | {v1 * 1e6:,.1f} us | {v1 / v0:.3f} |")


if __name__ == "__main__":
    main()
