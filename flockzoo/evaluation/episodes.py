"""Evaluate a policy on the batched core: episodes in parallel worlds -> per-episode records.

A policy is any callable `policy(obs, state) -> action` on batched tensors: obs (B, n, D),
state (B, k, k, C), action (B, n, 2) in [-1, 1]. Scripted baselines ignore `state`; the
paper's centralized actor ignores `obs`. Evaluation is deterministic given the seed.

Per episode (one world from reset to its first done) the record holds: `success` (the
env's success condition: flock_v1, `success_fraction` of the robots in the goal region;
flock_v0, the centroid), `navigation_time` [s] (time to goal: when success first held, NaN
if it did not), `time_bound` [s] (D(spawn centroid) / v_max, flock_v1; NaN in flock_v0),
`score` (success x time_bound / max(navigation_time, time_bound), SPL with time for path
length; NaN in flock_v0), `arrived_fraction` (robots in the goal region when the episode
ended, flock_v1), `last_robot_time` [s] (when every robot had been in the goal region: the
world keeps running after success until then or `max_cycles`; NaN if never, flock_v1), and
means over the episode's steps of `reward` (team reward per step, before flock_v0's arrival
bonus), `alignment`, `polarization`, `cohesion`, `group_area`, plus `min_distance`
(episode minimum, m), `contact_events_per_robot_minute` (contacts that start, robot-robot
or robot-wall, per robot per minute), `contact_time_fraction` (share of robot-steps in
contact), `collisions_per_robot_minute` (robot-steps in contact per robot-minute: not a
count of contacts, kept for the tables made with it) and `distance_travelled` (mean per
robot, m); `return` is the episode's undiscounted team return (what the env's rewards sum
to, flock_v0's arrival bonus included).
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
    "contact_events_per_robot_minute",
    "contact_time_fraction",
    "distance_travelled",
    "time_bound",
    "score",
    "arrived_fraction",
    "last_robot_time",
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
    world = core.world
    touching = torch.zeros((b, n), dtype=torch.bool)
    events = torch.zeros(b, dtype=torch.float64)
    v1 = core.config.version == 1
    nan = torch.full((b,), math.nan, dtype=torch.float64)
    time_bound = core.time_bound.double().cpu().clone() if v1 else nan.clone()
    arrived_at_end = nan.clone()
    last_robot = nan.clone()
    been_inside = torch.zeros((b, n), dtype=torch.bool)
    running = torch.ones(b, dtype=torch.bool)  # worlds still stepping (live, or waiting for
    # their last robot after success)
    goal = core.path.goal.double().cpu()
    min_distance = torch.full((b,), math.inf, dtype=torch.float64)
    success = torch.zeros(b, dtype=torch.bool)
    time_at_end = torch.zeros(b, dtype=torch.float64)
    travelled = torch.zeros(b, dtype=torch.float64)
    while bool(running.any()):
        action = policy(obs, core.state())
        result = core.step(action)
        obs = result.obs
        info = {k: v.double().cpu() for k, v in result.info.items()}
        contact = (world.robot_contact | world.wall_contact).cpu()
        started = (contact & ~touching).sum(-1).double()
        touching = contact
        if v1:
            been_inside |= (world.pos.double().cpu() - goal).norm(dim=-1) <= core.goal_radius
            everyone = been_inside.all(-1) & running & last_robot.isnan()
            last_robot = torch.where(everyone, info["time"], last_robot)
        mask = live.double()
        events += started * mask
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
        if v1:
            arrived_at_end = torch.where(done, info["arrived_fraction"], arrived_at_end)
        live &= ~done
        # after success a world runs on until every robot has been in the goal region
        waiting = success & last_robot.isnan() & (core.steps.cpu() < core.config.max_cycles)
        running = live | (waiting if v1 else torch.zeros_like(live))
    dt = core.config.dt
    records = []
    for w in range(b):
        count = float(steps[w])
        reached = bool(success[w])
        bound = float(time_bound[w])
        score = math.nan
        if v1:
            score = bound / max(float(time_at_end[w]), bound) if reached and bound > 0 else 0.0
            score = 1.0 if reached and bound <= 0 else score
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
                "contact_events_per_robot_minute": float(events[w]) / n / (count * dt / 60.0),
                "contact_time_fraction": float(sums["contacts"][w]) / n / count,
                "distance_travelled": float(travelled[w]),
                "time_bound": bound,
                "score": score,
                "arrived_fraction": float(arrived_at_end[w]),
                "last_robot_time": float(last_robot[w]),
            }
        )
    return records


def format_table(summary: dict[str, float], title: str = "") -> str:
    """A two-column markdown table of a summary."""
    lines = [f"| {title or 'metric'} | value |", "|---|---:|"]
    lines += [f"| {k} | {v:.4g} |" for k, v in summary.items()]
    return "\n".join(lines)
