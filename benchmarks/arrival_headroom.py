"""How much time a flock can still win on each task: the arrival bound against the best
scripted flock, episode by episode.

    python benchmarks/arrival_headroom.py [--tasks bends u-turn ...] [--docs docs/benchmark.md]
    python benchmarks/arrival_headroom.py --reuse-bounds --docs docs/benchmark.md

The score's bound is the time D(spawn centre) / v_max of the flock's *centre*. Success needs
ceil(0.9 n) robots in the goal region, so no flock can arrive before its ceil(0.9 n)-th
robot could, each driving alone at v_max along its own shortest route from its spawn: the
*arrival bound*, the ceil(0.9 n)-th smallest D(x_i) / v_max at the first step. It ignores
the start from rest, turning, the other robots and every contact, so it is a lower bound on
any flock's time, not a target. Against it, the best scripted reference's time (from the
shipped references, flockzoo/bench/references.json: T = T_bound / score per episode, same
maps and spawns) says how much of each episode is left for learning to win.

*Alone* is the same ceil(0.9 n)-th time with the start from rest and the turns counted: each
robot driven alone (the others removed, on the round's own map) from its spawn pose by the
field follower, full speed along the field's shortest-route direction, until it enters the
goal region (`solo_times`). Other robots can only stop or deflect a robot, so the last
column, the reference's time minus this, is about what any flock can still win (less a lone
robot's gain from a better route than the field follower's: tenths of a second, by the
arrival bound's column).

The bounds and the alone times depend on the task's maps and spawns only, not on the
references: after a new reference, `--reuse-bounds` takes them from the last output's episodes
(the n = 100 task's lone robots take minutes) and recomputes the reference's columns.

Output: docs/runs/arrival_headroom.json (per task and episode) and, with --docs, the table
between `<!-- begin headroom ... -->` and `<!-- end headroom -->` of the page.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flockzoo._threads import SCORING_THREADS
from flockzoo.bench import get_task, task_names
from flockzoo.bench.references import load_references
from flockzoo.bench.scoring import scored_rounds
from flockzoo.bench.tasks import TaskSpec

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "runs" / "arrival_headroom.json"


def arrival_bounds(task: TaskSpec, seeds: tuple[int, ...], episodes: int) -> list[dict[str, float]]:
    """(centre bound, arrival bound, solo time) of each scored episode, in the references'
    order: the rounds `flockzoo.bench.run_task` scores (`scored_rounds`), each reset with its
    spawn seed as `evaluate_on`'s first round resets it."""
    rows = []
    for core, _, map_seed, count, spawn in scored_rounds(task, episodes, seeds):
        need = math.ceil(core.config.success_fraction * task.n_agents)
        core.reset(seed=spawn)
        distance, _ = core.sample_field(core.world.pos.double())
        at_full_speed = (distance / core.config.max_linear_speed).sort(dim=-1).values
        solo = solo_times(task, core, count).sort(dim=-1).values
        for world in range(count):
            rows.append({
                "map_seed": math.nan if map_seed is None else float(map_seed),
                "centre_bound": float(core.time_bound[world]),
                "arrival_bound": float(at_full_speed[world, need - 1]),
                "solo_time": float(solo[world, need - 1]),
            })  # fmt: skip
    return rows


def solo_times(task: TaskSpec, core: Any, count: int) -> torch.Tensor:
    """(count, n) time [s] each robot of the core's first `count` worlds takes to enter the
    goal region *alone* (the other robots removed) from its spawn pose, driving the field
    follower: full speed along the field's direction phi(x), turning as the differential
    drive allows (inf if not within max_cycles). No flock can arrive before its ceil(0.9 n)-th
    robot would alone, if lone robots drive the field's shortest routes near-optimally: the
    other robots only ever stop or deflect one."""
    from flockzoo.batched import BatchedFlock

    n = task.n_agents
    # the round's own built map (a procedural map drawn for one robot would be another one)
    kwargs = {**task.env_kwargs(), "n_agents": 1, "scenario": core.scenario}
    lone = BatchedFlock(num_envs=count * n, **kwargs)
    lone.reset(seed=0)
    world = core.world
    poses = torch.cat([world.pos[:count], world.theta[:count].unsqueeze(-1)], dim=-1)
    lone.world.set_poses(poses.reshape(count * n, 1, 3))
    goal, radius = core.path.goal.to(lone.world.pos), core.goal_radius
    arrival = torch.full((count * n,), math.inf, dtype=torch.float64)
    for step in range(1, task.max_cycles + 1):
        _, phi = lone.sample_field(lone.world.pos)
        error = lone.world.theta - phi
        lone.step(torch.stack([error.cos(), -error.sin()], dim=-1))
        inside = ((lone.world.pos[:, 0] - goal).norm(dim=-1) <= radius) & arrival.isinf()
        arrival[inside] = step * core.config.dt
        if not arrival.isinf().any():
            break
    return arrival.reshape(count, n)


def best_reference(task: str, references: dict[str, Any]) -> tuple[str, list[float]]:
    """The label and per-episode scores of the reference with the highest mean score."""
    rows = {
        label: ref["tasks"][task]
        for label, ref in references["references"].items()
        if task in ref.get("tasks", {}) and label != "bound"
    }
    label = max(rows, key=lambda k: rows[k]["score"])
    return label, list(rows[label]["scores"])


def headroom(task_name: str, bounds: list[dict[str, float]] | None = None) -> dict[str, Any]:
    """The task's row of the table, with its per-episode rows; `bounds`: those rows' bounds
    from an earlier output (recomputed when None)."""
    references = load_references()
    task = get_task(task_name)
    seeds = tuple(references["seeds"])
    keys = ("map_seed", "centre_bound", "arrival_bound", "solo_time")
    if bounds is None:
        rows = arrival_bounds(task, seeds, references["episodes"])
    else:
        rows = [{k: row[k] for k in keys} for row in bounds]
    label, scores = best_reference(task_name, references)
    if len(scores) != len(rows):
        raise SystemExit(f"{task_name}: {len(scores)} reference episodes, {len(rows)} spawns")
    for row, score in zip(rows, scores, strict=True):
        row["reference_time"] = row["centre_bound"] / score if score > 0 else math.nan
    times = np.array([r["reference_time"] for r in rows])
    arrival = np.array([r["arrival_bound"] for r in rows])
    centre = np.array([r["centre_bound"] for r in rows])
    solo = np.array([r["solo_time"] for r in rows])
    gap = times - arrival
    return {
        "task": task_name,
        "n_agents": task.n_agents,
        "reference": label,
        "centre_bound": float(centre.mean()),
        "arrival_bound": float(arrival.mean()),
        "solo_time": float(np.mean(solo)),
        "reference_time": float(np.nanmean(times)),
        "gap_mean": float(np.nanmean(gap)),
        "gap_min": float(np.nanmin(gap)),
        "gap_max": float(np.nanmax(gap)),
        "solo_gap_mean": float(np.nanmean(times - solo)),
        "episodes": rows,
    }


def table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| task | n | centre bound [s] | arrival bound [s] | alone [s] | best scripted | "
        "its time [s] | left to win [s]: mean (min, max) | left against alone [s] |",
        "|---|---:|---:|---:|---:|---|---:|---|---:|",
    ]
    for r in results:
        lines.append(
            f"| `{r['task']}` | {r['n_agents']} | {r['centre_bound']:.1f} | "
            f"{r['arrival_bound']:.1f} | {r['solo_time']:.1f} | {r['reference']} | "
            f"{r['reference_time']:.1f} | "
            f"{r['gap_mean']:.2f} ({r['gap_min']:.2f}, {r['gap_max']:.2f}) | "
            f"{r['solo_gap_mean']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def write_docs(page: Path, results: list[dict[str, Any]]) -> None:
    text = page.read_text()
    begin = text.index("<!-- begin headroom")
    begin = text.index("\n", begin) + 1
    end = text.index("<!-- end headroom -->")
    page.write_text(text[:begin] + table(results) + "\n" + text[end:])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=task_names(), choices=task_names())
    parser.add_argument("--docs", type=Path, help="rewrite the headroom table of this page")
    parser.add_argument(
        "--reuse-bounds", action="store_true",
        help=f"take the bounds and alone times from {OUT.name}'s episodes",
    )  # fmt: skip
    args = parser.parse_args(argv)
    torch.set_num_threads(SCORING_THREADS)
    earlier: dict[str, Any] = {}
    provenance: dict[str, str] = {}
    if args.reuse_bounds:
        if not OUT.is_file():
            raise SystemExit(f"--reuse-bounds: no earlier output at {OUT}")
        last = json.loads(OUT.read_text())
        earlier = {r["task"]: r["episodes"] for r in last["tasks"]}
        provenance = {"bounds_command": last.get("bounds_command", last["command"])}
        missing = [name for name in args.tasks if name not in earlier]
        if missing:
            raise SystemExit(f"--reuse-bounds: {OUT} has no bounds for {missing}")
    results = []
    for name in args.tasks:
        results.append(headroom(name, earlier.get(name)))
        r = results[-1]
        print(f"{name}: arrival bound {r['arrival_bound']:.1f} s, alone {r['solo_time']:.1f} s, "
              f"{r['reference']} {r['reference_time']:.1f} s, left {r['gap_mean']:.2f} s "
              f"({r['solo_gap_mean']:.2f} s against alone)", flush=True)  # fmt: skip
    command = "python benchmarks/arrival_headroom.py " + shlex.join(sys.argv[1:])
    out = {"command": command.strip(), **provenance, "tasks": results}
    OUT.write_text(json.dumps(out, allow_nan=True))
    if args.docs:
        write_docs(args.docs, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
