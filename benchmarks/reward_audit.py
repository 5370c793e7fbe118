"""Reward audit: does the return order scripted behaviours by their time to the goal?

Usage::

    python benchmarks/reward_audit.py                                 # the full audit
    python benchmarks/reward_audit.py --maps corridor --agents 9 --episodes 2   # a quick look
    python benchmarks/reward_audit.py --agents 100 --procedural 0 --csv n100.csv
    python benchmarks/reward_audit.py --from-csv n9_25.csv n100.csv   # summarize saved runs
    python benchmarks/reward_audit.py --version 0 ...                 # flock_v0, same audit

Maps: every built-in scenario (``flockzoo.scenarios.names()`` without the procedural kinds)
and ``--procedural`` held-out maps of the ``procedural`` family (``scenario_seed`` from
``flockzoo.scenarios.procedural.eval_seeds``). For every map and population size n, each
behaviour of ``BEHAVIOURS`` runs ``--episodes`` episodes in one ``BatchedFlock`` reset with
the same seed, so every behaviour starts from the same spawns. The step loop is this
script's own: it records each world's per-step team reward r_t (the mean of the robots'
rewards) until the world's episode ends (success or ``max_cycles``).

Per episode (one CSV row): ``time`` [s] (time to goal; ``max_cycles * dt`` when the episode
failed, and then ``failed`` = 1), ``success``, ``return`` (sum of r_t), ``mean_reward``
(per step), ``disc_<gamma>`` (sum gamma^t r_t from t = 0), ``spike`` (max |r_t| / P90 |r_t|),
``r_min`` / ``r_max`` (lowest / highest step), ``contact_events_per_robot_minute`` (contacts
that start, per robot per minute; NaN in flock_v0, whose infos do not count them) and
``arrived_fraction`` (robots in the goal region when the episode ended).

Per cell (map x n), over all episodes of all behaviours: the Spearman rank correlation
between -time and (a) the return, (b) the mean per-step reward and (c) each gamma's
discounted return (``ρ ceiling``: the largest ρ any score can reach, as every failed
episode ties at the horizon; ``ρ return, arrived``: over the arriving episodes only); the
inversions (pairs of behaviours that arrived in every episode whose
mean times differ by more than ``--inversion-gap`` seconds while their mean returns order
them the other way); the largest spike and the step reward's range, checked against
``flockzoo.task.reward_v1_range`` (flock_v1). The goals: (a) and (c) >= 0.9, no inversion,
spike <= 20, every step inside the range. The summary in docs/environment.md is this
script's markdown output.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.stats import spearmanr
from tqdm import tqdm

from flockzoo import scenarios, task
from flockzoo.baselines import make_policy
from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.scenarios.procedural import eval_seeds

GAMMAS = (0.9, 0.99, 0.995, 0.998, 0.999)
"""Discounts whose return from t = 0 the audit correlates with time to goal."""

SPIKE_LIMIT = 20.0
"""Largest allowed max |r| / P90 |r| of an episode."""

CORRELATION_GOAL = 0.9
"""Smallest acceptable rank correlation between -time and the (discounted) return."""

PATH_LOOKAHEAD = 4.0
"""The env's `path_lookahead` [m] in every run (the lookahead boids read it; the reward does
not)."""


class ConstantCommand:
    """A fixed command for every robot: (1, 0), full speed along the arena's x axis (run with
    `action_frame="world"`)."""

    def __init__(self, command: tuple[float, float] = (1.0, 0.0)) -> None:
        self.command = torch.tensor(command)

    def __call__(self, obs: torch.Tensor, state: object = None) -> torch.Tensor:
        """(B, n, 2) copies of the command for obs (B, n, D)."""
        return self.command.to(obs).expand(*obs.shape[:-1], 2)


@dataclass(frozen=True)
class Behaviour:
    """A scripted behaviour of the audit: how to build its policy and the env options it needs."""

    name: str
    build: Callable[[FlockConfig, int], Callable[..., torch.Tensor]]
    options: dict[str, object] = field(default_factory=dict)


def _scripted(name: str, **params: object) -> Callable[[FlockConfig, int], Callable]:
    return lambda config, seed: make_policy(name, config, seed, **params)


BEHAVIOURS = (
    Behaviour("field", _scripted("field")),
    Behaviour("corner_cutter", _scripted("lookahead_boids", lookahead_weight=1.0)),
    Behaviour("lookahead_boids", _scripted("lookahead_boids", lookahead_weight=0.5)),
    Behaviour("tuned_boids", _scripted("tuned_boids")),
    Behaviour("path", _scripted("path")),
    Behaviour("align", _scripted("align")),
    Behaviour("constant", lambda config, seed: ConstantCommand(), {"action_frame": "world"}),
    Behaviour("zero", _scripted("zero")),
    Behaviour("random", _scripted("random")),
)
BEHAVIOUR_NAMES = tuple(b.name for b in BEHAVIOURS)

CSV_KEYS = (
    "version",
    "map",
    "n",
    "behaviour",
    "episode",
    "seed",
    "success",
    "failed",
    "time",
    "time_bound",
    "steps",
    "return",
    "mean_reward",
    *(f"disc_{g}" for g in GAMMAS),
    "spike",
    "r_min",
    "r_max",
    "contact_events_per_robot_minute",
    "arrived_fraction",
)


def built_in_maps() -> list[str]:
    """Every registered scenario but the procedural kinds."""
    return [name for name in scenarios.names() if not name.startswith("procedural")]


def parse_map(label: str) -> tuple[str, int]:
    """("procedural", 1000003) from "procedural:1000003"; (name, 0) from a plain name."""
    name, _, seed = label.partition(":")
    return name, int(seed) if seed else 0


@torch.no_grad()
def run_behaviour(
    behaviour: Behaviour,
    map_label: str,
    n: int,
    episodes: int,
    seed: int,
    max_cycles: int,
    version: int,
) -> list[dict[str, float | str]]:
    """`episodes` episodes of one behaviour on one map (worlds reset with `seed`): CSV rows."""
    name, scenario_seed = parse_map(map_label)
    core = BatchedFlock(
        num_envs=episodes,
        n_agents=n,
        scenario=name,
        max_cycles=max_cycles,
        scenario_seed=scenario_seed,
        version=version,
        path_lookahead=PATH_LOOKAHEAD,
        **behaviour.options,
    )
    policy = behaviour.build(core.config, seed)
    obs = core.reset(seed=seed)
    dt = core.config.dt
    time_bound = (
        core.time_bound.double().clone() if version == 1 else torch.full((episodes,), math.nan)
    )
    rewards = torch.zeros((episodes, max_cycles), dtype=torch.float64)
    live = torch.ones(episodes, dtype=torch.bool)
    steps = torch.zeros(episodes, dtype=torch.long)
    success = torch.zeros(episodes, dtype=torch.bool)
    events = torch.zeros(episodes, dtype=torch.float64)
    arrived = torch.full((episodes,), math.nan, dtype=torch.float64)
    for t in range(max_cycles):
        result = core.step(policy(obs, None))
        obs = result.obs
        team = result.reward.double().mean(-1)  # (B,)
        rewards[:, t] = torch.where(live, team, 0.0)
        steps += live.long()
        info = result.info
        if version == 1:
            events += torch.where(live, info["contact_events"].double(), 0.0)
        done = (result.terminated | result.truncated) & live
        success |= result.terminated & live
        if version == 1:
            arrived = torch.where(done, info["arrived_fraction"].double(), arrived)
        live &= ~done
        if not bool(live.any()):
            break
    discount = {g: torch.tensor(g, dtype=torch.float64) ** torch.arange(max_cycles) for g in GAMMAS}
    rows: list[dict[str, float | str]] = []
    for w in range(episodes):
        count = int(steps[w])
        r = rewards[w, :count].numpy()
        magnitude = np.abs(r)
        p90 = float(np.percentile(magnitude, 90))
        reached = bool(success[w])
        rows.append(
            {
                "version": version,
                "map": map_label,
                "n": n,
                "behaviour": behaviour.name,
                "episode": w,
                "seed": seed,
                "success": float(reached),
                "failed": float(not reached),
                "time": count * dt if reached else max_cycles * dt,
                "time_bound": float(time_bound[w]),
                "steps": count,
                "return": float(r.sum()),
                "mean_reward": float(r.mean()),
                **{
                    f"disc_{g}": float((rewards[w, :count] * discount[g][:count]).sum())
                    for g in GAMMAS
                },
                "spike": float(magnitude.max() / p90) if p90 > 0 else math.inf,
                "r_min": float(r.min()),
                "r_max": float(r.max()),
                "contact_events_per_robot_minute": (
                    float(events[w]) / n / (count * dt / 60.0) if version == 1 else math.nan
                ),
                "arrived_fraction": float(arrived[w]),
            }
        )
    return rows


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation (NaN when either side is constant)."""
    if len(set(x)) < 2 or len(set(y)) < 2:
        return math.nan
    return float(spearmanr(x, y).statistic)


def inversions(rows: list[dict], key: str, gap: float) -> list[tuple[str, str, float, float]]:
    """(faster, slower, time gap [s], `key` gap) for every pair of behaviours that arrived in
    every episode, the faster by more than `gap` s, while the slower has the higher mean `key`."""
    by_name: dict[str, list[dict]] = {}
    for row in rows:
        by_name.setdefault(str(row["behaviour"]), []).append(row)
    means = {
        name: (
            float(np.mean([r["time"] for r in group])),
            float(np.mean([r[key] for r in group])),
        )
        for name, group in by_name.items()
        if all(float(r["success"]) == 1.0 for r in group)
    }
    found = []
    for a, b in itertools.permutations(means, 2):
        (time_a, value_a), (time_b, value_b) = means[a], means[b]
        if time_b - time_a > gap and value_a < value_b:
            found.append((a, b, time_b - time_a, value_b - value_a))
    return found


def _with_tail(row: dict, gamma: float, dt: float = FlockConfig().dt) -> float:
    """The discounted return from t = 0 plus, for a failed episode, the least a trainer that
    bootstraps at truncation adds for the steps after it (-dt each): gamma^T (-dt) / (1 - gamma)."""
    tail = 0.0
    if float(row["failed"]) == 1.0:
        tail = gamma ** float(row["steps"]) * -dt / (1.0 - gamma)
    return float(row[f"disc_{gamma}"]) + tail


def summarize_cell(rows: list[dict], gap: float, low: float, high: float) -> dict:
    """The cell's correlations, inversions, spike and reward range (module docstring)."""
    minus_time = [-float(r["time"]) for r in rows]
    returns = [float(r["return"]) for r in rows]
    # ties in time (every failed episode reads max_cycles * dt) cap rho below 1: the ceiling is
    # rho against a score that orders by time and breaks the ties by return
    order = sorted(range(len(rows)), key=lambda i: (minus_time[i], returns[i]))
    ideal = [0.0] * len(rows)
    for rank, i in enumerate(order):
        ideal[i] = float(rank)
    arrived = [i for i, r in enumerate(rows) if float(r["success"]) == 1.0]
    cell = {
        "map": rows[0]["map"],
        "n": int(rows[0]["n"]),
        "episodes": len(rows),
        "rho_ceiling": spearman(minus_time, ideal),
        "rho_return_arrived": spearman(
            [minus_time[i] for i in arrived], [returns[i] for i in arrived]
        ),
        "rho_return": spearman(minus_time, returns),
        "rho_reward": spearman(minus_time, [float(r["mean_reward"]) for r in rows]),
        **{f"rho_{g}": spearman(minus_time, [float(r[f"disc_{g}"]) for r in rows]) for g in GAMMAS},
        **{f"rho_{g}_tail": spearman(minus_time, [_with_tail(r, g) for r in rows]) for g in GAMMAS},
        "inversions": inversions(rows, "return", gap),
        **{f"inversions_{g}": inversions(rows, f"disc_{g}", gap) for g in GAMMAS},
        "spike": max(float(r["spike"]) for r in rows),
        "r_min": min(float(r["r_min"]) for r in rows),
        "r_max": max(float(r["r_max"]) for r in rows),
    }
    cell["in_range"] = low - 1e-9 <= cell["r_min"] and cell["r_max"] <= high + 1e-9
    return cell


def cells_of(rows: list[dict], gap: float, version: int) -> list[dict]:
    """Every (map, n) cell's summary, in the order the rows came."""
    low, high = task.reward_v1_range(FlockConfig()) if version == 1 else (-math.inf, math.inf)
    grouped: dict[tuple[str, int], list[dict]] = {}
    for row in rows:
        grouped.setdefault((str(row["map"]), int(row["n"])), []).append(row)
    return [summarize_cell(group, gap, low, high) for group in grouped.values()]


def _fmt(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.2f}"


def markdown(rows: list[dict], gap: float, version: int) -> str:
    """The audit summary: one line per cell, the goals' tally, the behaviours' means."""
    cells = cells_of(rows, gap, version)
    gamma_heads = " | ".join(f"ρ γ={g}" for g in GAMMAS)
    lines = [
        f"| map | n | ρ return | ρ per-step | {gamma_heads} | ρ ceiling | ρ return, arrived "
        f"| inversions > {gap:g} s | spike max | step range |",
        "|---|---:|---:|---:|" + "---:|" * (len(GAMMAS) + 2) + "---|---:|---|",
    ]
    for c in cells:
        inv = "; ".join(f"{a} < {b} ({dt:.1f} s)" for a, b, dt, _ in c["inversions"]) or "none"
        rhos = " | ".join(_fmt(c[f"rho_{g}"]) for g in GAMMAS)
        flag = "" if c["in_range"] else " **out of range**"
        lines.append(
            f"| {c['map']} | {c['n']} | {_fmt(c['rho_return'])} | {_fmt(c['rho_reward'])} | "
            f"{rhos} | {_fmt(c['rho_ceiling'])} | {_fmt(c['rho_return_arrived'])} | "
            f"{inv} | {c['spike']:.2f} | [{c['r_min']:.3f}, {c['r_max']:.3f}]{flag} |"
        )
    lines += ["", *goal_tally(cells), "", *behaviour_table(rows)]
    return "\n".join(lines)


def goal_tally(cells: list[dict]) -> list[str]:
    """Worst cell per criterion and the cells that miss each goal."""

    def worst(key: str) -> str:
        finite = [c for c in cells if not math.isnan(c[key])]
        if not finite:
            return "–"
        c = min(finite, key=lambda c: c[key])
        misses = sum(c[key] < CORRELATION_GOAL for c in finite)
        # a cell whose ceiling is below the goal misses it whatever the score; count apart the
        # misses that ties do not explain
        beyond = sum(c[key] < min(CORRELATION_GOAL, c["rho_ceiling"]) - 0.005 for c in finite)
        return (
            f"{c[key]:.3f} ({c['map']}, n = {c['n']}); {misses} of {len(finite)} cells < 0.9, "
            f"{beyond} of them below min(0.9, ρ ceiling)"
        )

    lines = [
        f"- cells: {len(cells)}; ρ ceiling < 0.9 in "
        f"{sum(c['rho_ceiling'] < CORRELATION_GOAL for c in cells)}",
        f"- worst ρ return: {worst('rho_return')}",
        f"- worst ρ per-step: {worst('rho_reward')}",
    ]
    lines += [
        f"- worst ρ γ={g}: {worst(f'rho_{g}')}; "
        f"inversions: {sum(len(c[f'inversions_{g}']) for c in cells)}"
        for g in GAMMAS
    ]
    lines += [
        f"- worst ρ γ={g} with the truncation tail (`_with_tail`): {worst(f'rho_{g}_tail')}"
        for g in GAMMAS
    ]
    spike = max(cells, key=lambda c: c["spike"])
    lines += [
        f"- inversions of the return > gap: {sum(len(c['inversions']) for c in cells)}",
        f"- largest spike: {spike['spike']:.2f} ({spike['map']}, n = {spike['n']})",
        f"- step reward: [{min(c['r_min'] for c in cells):.4f}, "
        f"{max(c['r_max'] for c in cells):.4f}]; cells out of range: "
        f"{sum(not c['in_range'] for c in cells)}",
    ]
    return lines


def behaviour_table(rows: list[dict]) -> list[str]:
    """Per n and behaviour, over every map and episode: success, time, return, per-step."""
    lines = [
        "| n | behaviour | success | time [s] | return | per-step | contact events/robot-min |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    keys = sorted({(int(r["n"]), str(r["behaviour"])) for r in rows}, key=lambda k: k[0])
    for n, name in sorted(keys, key=lambda k: (k[0], BEHAVIOUR_NAMES.index(k[1]))):
        group = [r for r in rows if int(r["n"]) == n and r["behaviour"] == name]
        mean = {k: float(np.mean([float(r[k]) for r in group])) for k in CSV_KEYS[6:]}
        lines.append(
            f"| {n} | {name} | {mean['success']:.2f} | {mean['time']:.1f} | "
            f"{mean['return']:.2f} | {mean['mean_reward']:.4f} | "
            f"{mean['contact_events_per_robot_minute']:.2f} |"
        )
    return lines


def read_csv(paths: Sequence[str]) -> list[dict]:
    """The rows of saved audit CSVs."""
    rows: list[dict] = []
    for path in paths:
        with open(path, newline="") as handle:
            for row in csv.DictReader(handle):
                rows.append(
                    {k: v if k in ("map", "behaviour") else float(v) for k, v in row.items()}
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--maps", nargs="+", default=None, help="built-in maps (default: all)")
    parser.add_argument("--procedural", type=int, default=20, help="held-out procedural maps")
    parser.add_argument("--agents", type=int, nargs="+", default=[9, 25, 100])
    parser.add_argument("--behaviours", nargs="+", default=list(BEHAVIOUR_NAMES))
    parser.add_argument("--episodes", type=int, default=4, help="episodes per behaviour")
    parser.add_argument("--seed", type=int, default=2_000_000_000, help="reset seed")
    parser.add_argument("--max-cycles", type=int, default=1000)
    parser.add_argument("--version", type=int, default=1, choices=(0, 1))
    parser.add_argument("--inversion-gap", type=float, default=2.0, help="seconds")
    parser.add_argument("--csv", default="reward_audit.csv", help="per-episode rows")
    parser.add_argument("--markdown", default=None, help="also write the summary here")
    parser.add_argument("--from-csv", nargs="+", default=None, help="summarize saved rows only")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.behaviours) - set(BEHAVIOUR_NAMES))
    if unknown:
        parser.error(f"unknown behaviour(s) {unknown}; known: {list(BEHAVIOUR_NAMES)}")
    started = time.perf_counter()
    if args.from_csv:
        rows = read_csv(args.from_csv)
        version = int(rows[0]["version"])
    else:
        version = args.version
        maps = list(args.maps if args.maps is not None else built_in_maps())
        maps += [f"procedural:{s}" for s in eval_seeds(args.procedural)] if args.procedural else []
        chosen = [b for b in BEHAVIOURS if b.name in args.behaviours]
        jobs = [(n, m, b) for n in args.agents for m in maps for b in chosen]
        rows = []
        with open(args.csv, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=CSV_KEYS)
            writer.writeheader()
            for n, map_label, behaviour in tqdm(jobs, desc="reward audit", file=sys.stderr):
                cell_rows = run_behaviour(
                    behaviour, map_label, n, args.episodes, args.seed, args.max_cycles, version
                )
                writer.writerows(cell_rows)
                handle.flush()
                rows.extend(cell_rows)
    summary = markdown(rows, args.inversion_gap, version)
    print(summary)
    print(f"\n({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    if args.markdown:
        with open(args.markdown, "w") as handle:
            handle.write(summary + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
