"""Are ``procedural`` maps solvable? Scripted flocks on held-out seeds, for docs/scenarios.md.

    python benchmarks/procedural_solvability.py --agents 9 --seeds 20 --episodes 2
    python benchmarks/procedural_solvability.py --agents 49 --seeds 5 --episodes 1

For each of ``--seeds`` held-out seeds (``procedural.eval_seeds``, from 1,000,000 up) and each
policy (``path``: drive along the path tangent; ``boids``: default boids), runs ``--episodes``
episodes of ``max_cycles = 1000`` steps on ``scenario="procedural"`` with that
``scenario_seed`` and prints one row per (seed, policy), then a markdown table per kind:
success rate, mean time to goal [s] over the successful episodes (with its range), and
contacts per robot-minute. ``--csv`` also writes the rows.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from flockzoo import scenarios
from flockzoo.baselines import make_policy
from flockzoo.config import FlockConfig
from flockzoo.evaluation.episodes import evaluate
from flockzoo.scenarios import procedural

POLICIES = ("path", "boids")


def run(n: int, seeds: list[int], episodes: int) -> list[dict[str, object]]:
    rows = []
    config = FlockConfig()
    for seed in seeds:
        scenario = scenarios.make("procedural", n, seed, config.robot_radius)
        for name in POLICIES:
            t0 = time.perf_counter()
            result = evaluate(
                make_policy(name, config, seed=seed),
                n_agents=n,
                scenario="procedural",
                scenario_seed=seed,
                episodes=episodes,
                seed=seed,
            )
            times = [r["navigation_time"] for r in result.records if r["success"]]
            row = {
                "n": n,
                "seed": seed,
                "kind": procedural.kind_of(seed),
                "path_m": round(scenario.path.length, 2),
                "policy": name,
                "episodes": episodes,
                "successes": len(times),
                "time_s": float(np.mean(times)) if times else math.nan,
                "contacts": float(
                    np.mean([r["collisions_per_robot_minute"] for r in result.records])
                ),
                "wall_s": round(time.perf_counter() - t0, 1),
            }
            print(
                f"n={n} seed={seed} {row['kind']:<9} path={row['path_m']:5.2f} m {name:<6}"
                f" success {len(times)}/{episodes} time {row['time_s']:.1f} s "
                f"contacts {row['contacts']:.2f}/robot-min ({row['wall_s']} s)",
                flush=True,
            )
            rows.append(row)
    return rows


def table(rows: list[dict[str, object]]) -> str:
    groups: dict[tuple, list[dict[str, object]]] = defaultdict(list)
    for row in rows:
        groups[(row["n"], row["kind"], row["policy"])].append(row)
        groups[(row["n"], "all", row["policy"])].append(row)
    lines = [
        "| n | kind | policy | maps | success | time to goal [s] (min-max) "
        "| contacts / robot-min |",
        "|---:|---|---|---:|---:|---|---:|",
    ]
    order = {k: i for i, k in enumerate((*procedural.KINDS, "all"))}
    for (n, kind, policy), group in sorted(
        groups.items(), key=lambda kv: (kv[0][0], order[kv[0][1]], kv[0][2])
    ):
        done = sum(int(r["successes"]) for r in group)
        total = sum(int(r["episodes"]) for r in group)
        times = [float(r["time_s"]) for r in group if not math.isnan(float(r["time_s"]))]
        span = f"{np.mean(times):.1f} ({min(times):.1f}-{max(times):.1f})" if times else "-"
        contacts = np.mean([float(r["contacts"]) for r in group])
        lines.append(
            f"| {n} | {kind} | {policy} | {len(group)} | {done}/{total} | {span} | {contacts:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agents", type=int, nargs="+", default=[9])
    parser.add_argument("--seeds", type=int, default=20, help="held-out seeds per population")
    parser.add_argument(
        "--seed-list", type=int, nargs="+", default=None, help="these seeds instead of --seeds"
    )
    parser.add_argument("--episodes", type=int, default=2, help="episodes per (seed, policy)")
    parser.add_argument("--csv", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args()
    rows = []
    for n in args.agents:
        seeds = args.seed_list or procedural.eval_seeds(args.seeds)
        rows += run(n, seeds, args.episodes)
    print()
    print(table(rows))
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
