"""Where one PettingZoo step of flockzoo goes: time and profile ``env.step`` at n robots.

Usage::

    python benchmarks/profile_pz_step.py                 # n = 9, 5,000 steps, time only
    python benchmarks/profile_pz_step.py --profile       # plus the cProfile top 25 (tottime)

The env is built with a horizon of 10**9 steps (no episode ends), warmed up for 200 steps and
stepped with a pool of 64 random action dicts (float32 arrays, the common input); torch runs
with one intra-op thread. The time is the mean over ``--steps`` steps without the profiler;
the profile is a second pass of as many steps (its times include cProfile's own overhead).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import numpy as np
import torch

import flockzoo


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=9, help="robots n (default 9)")
    p.add_argument("--steps", type=int, default=5000, help="timed steps (default 5000)")
    p.add_argument("--profile", action="store_true", help="also print the cProfile top 25")
    args = p.parse_args()
    torch.set_num_threads(1)
    env = flockzoo.parallel_env(args.agents, max_cycles=10**9)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = [
        {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.possible_agents}
        for _ in range(64)
    ]
    for i in range(200):
        env.step(pool[i % 64])
    start = time.perf_counter()
    for i in range(args.steps):
        env.step(pool[i % 64])
    per_step = (time.perf_counter() - start) / args.steps
    print(f"n = {args.agents}: {per_step * 1e6:.1f} us per env.step ({args.steps} steps)")
    if args.profile:
        profiler = cProfile.Profile()
        profiler.enable()
        for i in range(args.steps):
            env.step(pool[i % 64])
        profiler.disable()
        pstats.Stats(profiler).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    main()
