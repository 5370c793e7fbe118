"""Evaluate a policy on the batched core: episodes in parallel worlds -> per-episode records.

A policy is any callable `policy(obs, state) -> action` on batched tensors: obs (B, n, D),
state (B, k, k, C), action (B, n, 2) in [-1, 1]. Scripted baselines ignore `state`; the
paper's centralized actor ignores `obs`. Evaluation is deterministic given the seed.

Per episode (one world from reset to its first done) the record holds: `success` (reached
the goal), `navigation_time` [s] (time to the goal, NaN if it was not reached), and means
over the episode's steps of `reward` (team reward per step, before the arrival bonus),
`alignment`, `polarization`, `cohesion`,
`group_area`, plus `min_distance` (episode minimum, m), `collisions_per_robot_minute`
and `distance_travelled` (mean per robot, m); `return` is the episode's undiscounted team
return with the arrival bonus (what the env's rewards sum to).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from flockzoo import task
from flockzoo.batched import BatchedFlock
from flockzoo.geometry import Scenario
from flockzoo.policy import Policy

RECORD_KEYS = (
    "success",
    "navigation_time",
    "steps",
    "reward",
    "return",
    "alignment",
    "polarization",
    "cohesion",
    "group_area",
    "min_distance",
    "collisions_per_robot_minute",
    "distance_travelled",
)


@dataclass
class EvalResult:
    """Per-episode records and their summary."""

    records: list[dict[str, float]]

    def summary(self) -> dict[str, float]:
        """Mean of every record key over episodes (navigation time over successful ones)."""
        out: dict[str, float] = {"episodes": float(len(self.records))}
        for key in RECORD_KEYS:
            values = np.array([r[key] for r in self.records], dtype=float)
            finite = values[np.isfinite(values)]
            out[key] = float(finite.mean()) if len(finite) else math.nan
        out["success_rate"] = out.pop("success")
        return out


@torch.no_grad()
def evaluate(
    policy: Policy,
    n_agents: int = 9,
    scenario: str | os.PathLike[str] | Scenario = "open",
    episodes: int = 4,
    seed: int = 0,
    num_envs: int | None = None,
    max_cycles: int = 1000,
    **options: Any,
) -> EvalResult:
    """Run `episodes` episodes (`num_envs` at a time, default all at once)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    num_envs = min(episodes, num_envs or episodes)
    core = BatchedFlock(
        num_envs=num_envs, n_agents=n_agents, scenario=scenario, max_cycles=max_cycles, **options
    )
    return evaluate_on(core, policy, episodes, seed)


@torch.no_grad()
def evaluate_on(core: BatchedFlock, policy: Policy, episodes: int, seed: int = 0) -> EvalResult:
    """[`evaluate`][flockzoo.evaluation.evaluate] on an existing core (reused across policies and
    seeds by a sweep).

    Rounds of `core.num_envs` parallel episodes run until `episodes` are done; round j
    resets with seed `seed + 7919 j`, so the result depends only on (core setup, seed).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    records: list[dict[str, float]] = []
    round_index = 0
    while len(records) < episodes:
        records.extend(_run_round(core, policy, seed + 7919 * round_index))
        round_index += 1
    return EvalResult(records[:episodes])


def _run_round(core: BatchedFlock, policy: Policy, seed: int) -> list[dict[str, float]]:
    """Every world of `core` runs one episode; worlds that finish early stop counting."""
    b, n = core.num_envs, core.n_agents
    obs = core.reset(seed=seed)
    live = torch.ones(b, dtype=torch.bool)
    sums = {
        k: torch.zeros(b, dtype=torch.float64)
        for k in (
            "reward",
            "return",
            "alignment",
            "polarization",
            "cohesion",
            "group_area",
            "contacts",
        )
    }
    steps = torch.zeros(b, dtype=torch.float64)
    min_distance = torch.full((b,), math.inf, dtype=torch.float64)
    success = torch.zeros(b, dtype=torch.bool)
    time_at_end = torch.zeros(b, dtype=torch.float64)
    travelled = torch.zeros(b, dtype=torch.float64)
    while bool(live.any()):
        action = policy(obs, core.state())
        result = core.step(action)
        obs = result.obs
        info = {k: v.double().cpu() for k, v in result.info.items()}
        mask = live.double()
        steps += mask
        team = result.reward.double().mean(-1).cpu()
        bonus = task.goal_bonus(result.terminated, core.steps, core.config).cpu()
        sums["return"] += team * mask
        sums["reward"] += (team - bonus) * mask
        for key in ("alignment", "polarization", "cohesion", "group_area"):
            sums[key] += info[key] * mask
        sums["contacts"] += (info["robot_collisions"] + info["wall_collisions"]) * mask
        min_distance = torch.where(
            live, torch.minimum(min_distance, info["min_distance"]), min_distance
        )
        done = (result.terminated | result.truncated).cpu() & live
        success |= result.terminated.cpu() & live
        time_at_end = torch.where(done, info["time"], time_at_end)
        travelled = torch.where(done, info["distance_travelled"], travelled)
        live &= ~done
    dt = core.config.dt
    records = []
    for w in range(b):
        count = float(steps[w])
        records.append(
            {
                "success": float(success[w]),
                "navigation_time": float(time_at_end[w]) if bool(success[w]) else math.nan,
                "steps": count,
                "reward": float(sums["reward"][w]) / count,
                "return": float(sums["return"][w]),
                "alignment": float(sums["alignment"][w]) / count,
                "polarization": float(sums["polarization"][w]) / count,
                "cohesion": float(sums["cohesion"][w]) / count,
                "group_area": float(sums["group_area"][w]) / count,
                "min_distance": float(min_distance[w]),
                "collisions_per_robot_minute": float(sums["contacts"][w]) / n / (count * dt / 60.0),
                "distance_travelled": float(travelled[w]),
            }
        )
    return records


def format_table(summary: dict[str, float], title: str = "") -> str:
    """A two-column markdown table of a summary."""
    lines = [f"| {title or 'metric'} | value |", "|---|---:|"]
    lines += [f"| {k} | {v:.4g} |" for k, v in summary.items()]
    return "\n".join(lines)
