"""Large worlds: throughput and memory per robot at n = 1,000 (B = 1) and n = 400 (B = 16).

Usage::

    python benchmarks/bench_scale.py                  # flockzoo and VMAS flocking, one run
    python benchmarks/bench_scale.py --only flockzoo  # flockzoo alone (VMAS takes minutes to build)

Cases: flockzoo's PettingZoo env at n = 1,000 and its batched core at (n, B) = (1000, 1) and
(400, 16), scenario ``open``; VMAS ``flocking`` at the same two (n, B), whose spawn distance
is shrunk so that it can place that many agents (``peers.vmas_spawn_options``). Throughput is
timed as in ``bench_env.py`` (round-robin repeats, medians, ``_timing``).

Memory per robot: each case is built in a fresh process, which reports the growth of its peak
resident set (``VmHWM``) from after the imports to after construction, the first reset and
10 steps, divided by B x n. It counts everything the case allocates (numpy, torch and
Python objects, scratch of the compiled kernels), not only what ``tracemalloc`` sees.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from _timing import (
    Stepper,
    calibrate,
    format_table,
    load_average,
    machine_info,
    measure_interleaved,
    set_threads,
)
from bench_env import FZ_BATCHED, FZ_PZ, VMAS, Case, FlockzooBatched, FlockzooParallel
from peers import WARMUP, VMASFlocking

MEMORY_STEPS = 10
"""Steps a memory probe takes after the first reset (scratch that grows on use counts)."""


def cases() -> list[Case]:
    """Every case, flockzoo first."""
    return [
        Case(FZ_PZ, 1000, 1, lambda: FlockzooParallel(1000), "flockzoo"),
        Case(FZ_BATCHED, 1000, 1, lambda: FlockzooBatched(1000, 1), "flockzoo"),
        Case(FZ_BATCHED, 400, 16, lambda: FlockzooBatched(400, 16), "flockzoo"),
        Case(VMAS, 1000, 1, lambda: VMASFlocking(1000, 1), "peers"),
        Case(VMAS, 400, 16, lambda: VMASFlocking(400, 16), "peers"),
    ]


def peak_rss_kib() -> int:
    """This process's peak resident set [KiB] (``VmHWM`` of ``/proc/self/status``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise RuntimeError("no VmHWM in /proc/self/status")


def probe_memory(key: str) -> None:
    """Child process: build case ``key``, step it, print its peak-RSS growth as JSON."""
    case = next(c for c in cases() if c.key == key)
    before = peak_rss_kib()
    stepper = case.build()
    for _ in range(MEMORY_STEPS):
        stepper.step()
    grown = peak_rss_kib() - before
    robots = case.n_agents * case.num_envs
    print(json.dumps({"key": key, "kib": grown, "kib_per_robot": grown / robots}))


def memory(case: Case) -> dict[str, float] | None:
    """The memory probe of ``case`` in a fresh process, or None when it failed."""
    done = subprocess.run(
        [sys.executable, __file__, "--probe-memory", case.key],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        print(f"memory probe of {case.key} failed:\n{done.stderr[-2000:]}", file=sys.stderr)
        return None
    return json.loads(done.stdout.strip().splitlines()[-1])


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--only", choices=("all", "flockzoo", "peers"), default="all")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per case (median)")
    p.add_argument("--target-s", type=float, default=1.5, help="seconds per repeat")
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    p.add_argument("--no-memory", action="store_true", help="skip the memory probes")
    p.add_argument("--probe-memory", metavar="KEY", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    if args.probe_memory:
        set_threads(args.threads)
        probe_memory(args.probe_memory)
        return
    set_threads(args.threads)
    selected = [c for c in cases() if args.only in ("all", c.group)]
    load_start = load_average()
    steppers: list[Stepper] = []
    n_steps: list[int] = []
    for case in selected:
        print(f"building {case.key}", file=sys.stderr, flush=True)
        stepper = case.build()
        for _ in range(WARMUP):
            stepper.step()
        steppers.append(stepper)
        n_steps.append(calibrate(stepper.step, args.target_s))
    results = measure_interleaved(steppers, n_steps, args.repeats)
    load_end = load_average()
    info = machine_info()
    print(
        f"{info['cpu']}, {info['cores']} cores, torch {info['torch']} with "
        f"{info['torch threads']} threads; load average at start {load_start}, at end "
        f"{load_end}; median of {args.repeats} repeats of about {args.target_s} s\n"
    )
    baselines = {
        f"{FZ_BATCHED} n=1000 B=1": f"{VMAS} n=1000 B=1",
        f"{FZ_BATCHED} n=400 B=16": f"{VMAS} n=400 B=16",
    }
    print(format_table(results, baselines))
    if not args.no_memory:
        print("\n| case | peak RSS growth [MiB] | per robot [KiB] |\n|---|--:|--:|")
        for case in selected:
            got = memory(case)
            if got is not None:
                print(f"| {case.key} | {got['kib'] / 1024:,.1f} | {got['kib_per_robot']:,.2f} |")


if __name__ == "__main__":
    main()
