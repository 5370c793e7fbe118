"""Reward audit: what each scripted behaviour earns, next to whether and how fast it flocks.

Usage::

    python benchmarks/reward_audit.py                       # n = 9 and 100, every scenario
    python benchmarks/reward_audit.py --agents 9 --episodes 2 --out audit_n9.json
    python benchmarks/reward_audit.py --agents 100 --out audit_n100.json

For every built-in scenario (``flockzoo.scenarios.names()``), population size and behaviour
(``random``, ``zero`` = wild motion, ``align`` = face the path and stop, ``boids``, ``path`` =
the path follower), ``--episodes`` episodes of at most ``--max-cycles`` steps run through
:func:`flockzoo.evaluation.evaluate` (evaluation seeds 0, 7919, ...). Reported per row:

* ``team``: mean per-step team reward before the arrival bonus (env run with
  ``reward_goal = 0``), over the steps each episode lasted;
* ``robot``: the same with ``per_agent_reward = true`` (mean over robots of each robot's own
  reward; same trajectories: the reward does not act on the dynamics);
* ``return/T``: the episode's undiscounted team return over the horizon with the default
  arrival bonus, ``sum_t R_t + reward_goal * R_max * (T - t_goal)``, divided by the horizon
  T = ``--max-cycles`` (so it is on the per-step scale; it orders behaviours by time to goal);
* ``success`` (fraction of episodes whose flock centroid reached the goal region) and
  ``time`` (mean time to the goal over the successful ones, s);
* ``contacts`` per robot-minute and ``travelled`` (m per robot).

The markdown tables in docs/environment.md (reward audit) are this script's output.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from flockzoo import scenarios
from flockzoo.baselines import make_policy
from flockzoo.config import FlockConfig
from flockzoo.evaluation import evaluate

BEHAVIOURS = ("random", "zero", "align", "boids", "path")


def audit_cell(
    policy: str, scenario: str, agents: int, episodes: int, max_cycles: int, seed: int = 0
) -> dict[str, float | str | int]:
    """One (behaviour, scenario, n) row of the audit (module docstring has the columns)."""
    config = FlockConfig()
    runs = {}
    for label, options in (("team", {}), ("robot", {"per_agent_reward": True})):
        runs[label] = evaluate(
            make_policy(policy, config, seed=seed),
            n_agents=agents,
            scenario=scenario,
            episodes=episodes,
            seed=seed,
            max_cycles=max_cycles,
            reward_goal=0.0,
            **options,
        )
    records = runs["team"].records
    returns = []
    for record in records:
        total = record["reward"] * record["steps"]
        if record["success"]:
            total += config.reward_goal * config.reward_max * (max_cycles - record["steps"])
        returns.append(total / max_cycles)
    summary = runs["team"].summary()
    return {
        "policy": policy,
        "scenario": scenario,
        "agents": agents,
        "episodes": episodes,
        "team": summary["reward"],
        "robot": runs["robot"].summary()["reward"],
        "return_per_step": sum(returns) / len(returns),
        "success": summary["success_rate"],
        "time": summary["navigation_time"],
        "alignment": summary["alignment"],
        "contacts": summary["collisions_per_robot_minute"],
        "travelled": summary["distance_travelled"],
    }


def markdown(rows: list[dict], agents: int) -> str:
    """The audit table of one population size."""
    lines = [
        f"n = {agents}:",
        "",
        "| scenario | behaviour | team | robot | return/T | success | time [s] | alignment "
        "| contacts/robot-min | travelled [m] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if r["agents"] != agents:
            continue
        t = "–" if math.isnan(r["time"]) else f"{r['time']:.1f}"
        lines.append(
            f"| {r['scenario']} | {r['policy']} | {r['team']:.1f} | {r['robot']:.1f} | "
            f"{r['return_per_step']:.1f} | {r['success']:.2f} | {t} | {r['alignment']:.3f} | "
            f"{r['contacts']:.2f} | {r['travelled']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[9, 100])
    parser.add_argument("--scenarios", nargs="+", default=list(scenarios.names()))
    parser.add_argument("--policies", nargs="+", default=list(BEHAVIOURS), choices=BEHAVIOURS)
    parser.add_argument("--episodes", type=int, default=3, help="episodes per cell")
    parser.add_argument("--max-cycles", type=int, default=1000, help="horizon T in steps")
    parser.add_argument("--out", default=None, help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    rows = []
    for agents in args.agents:
        for scenario in args.scenarios:
            for policy in args.policies:
                started = time.perf_counter()
                row = audit_cell(policy, scenario, agents, args.episodes, args.max_cycles)
                rows.append(row)
                print(
                    f"# {scenario} n={agents} {policy}: team {row['team']:.1f}, "
                    f"return/T {row['return_per_step']:.1f}, success {row['success']:.2f} "
                    f"({time.perf_counter() - started:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
                if args.out:
                    with open(args.out, "w") as handle:
                        json.dump(rows, handle, indent=1)
    for agents in args.agents:
        print(markdown(rows, agents))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
