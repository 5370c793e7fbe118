"""Does a recipe hold what it learned? The best epoch against the last, per training seed.

    python benchmarks/stability.py --runs /tmp/lb_runs/ddpg-centralized/bends --task bends \
        [--out docs/runs/stability_centralized_bends.json]

For every run folder `seed*` under --runs (what `benchmarks/leaderboard.py` trains), the
epoch the in-training evaluation chose (`best.pt`) and the last epoch are both scored on the
task's held-out episodes (the benchmark's 8 episodes x evaluation seeds 0 and 1, as the
leaderboard and the references), so that a run which only looks good by its best epoch shows
as such. A seed is *stable* when its last epoch's success is within 0.1 of its best epoch's.
Prints a markdown table; --out keeps the numbers.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from flockzoo._threads import SCORING_THREADS, torch_threads
from flockzoo.bench import score
from flockzoo.bench.report import policy_source
from flockzoo.specs import BenchSpec


def scored(run: Path, which: str, task: str) -> dict[str, float]:
    """Success, time to goal (successful episodes), contacts and score of `run:which`."""
    source = str(run) if which == "best" else f"{run}:{which}"
    _, factory, interface, _ = policy_source(BenchSpec(checkpoint=source))
    result = score(factory=factory, tasks=[task], interface=interface).results[0]
    episodes = result.episodes
    times = [e["navigation_time"] for e in episodes if e["success"] > 0]
    return {
        "score": float(np.mean([e["score"] for e in episodes])),
        "success": float(np.mean([e["success"] for e in episodes])),
        "time_to_goal": float(np.mean(times)) if times else math.nan,
        "contacts": float(np.mean([e["contact_events_per_robot_minute"] for e in episodes])),
    }


def one_run(run: Path, task: str) -> dict[str, Any]:
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    best = json.loads((run / "best.json").read_text()) if (run / "best.json").exists() else {}
    return {
        "run": run.name,
        "epochs": len(rows),
        "best_epoch": int(best.get("epoch", -1)),
        "wall_s": float(rows[-1]["wall_time"]),
        "best": scored(run, "best", task),
        "last": scored(run, "last", task),
    }


def table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| seed | epochs | best epoch | best: success | best: score | last: success | "
        "last: score | last: time [s] | last: contacts / robot-min | stable | wall [s] |",
        "|---|--:|--:|--:|--:|--:|--:|--:|--:|---|--:|",
    ]
    for r in results:
        b, last = r["best"], r["last"]
        stable = abs(last["success"] - b["success"]) <= 0.1
        lines.append(
            f"| {r['run'].removeprefix('seed')} | {r['epochs']} | {r['best_epoch']} | "
            f"{b['success']:.2f} | {b['score']:.3f} | {last['success']:.2f} | "
            f"{last['score']:.3f} | {last['time_to_goal']:.1f} | {last['contacts']:.1f} | "
            f"{'yes' if stable else 'no'} | {r['wall_s']:.0f} |"
        )
    stable = sum(abs(r["last"]["success"] - r["best"]["success"]) <= 0.1 for r in results)
    lines.append(f"\n{stable} of {len(results)} seeds stable (last within 0.1 of best).")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, required=True, help="folder of seed* run folders")
    parser.add_argument("--task", required=True)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    runs = sorted(p for p in args.runs.glob("seed*") if p.is_dir())
    if not runs:
        raise SystemExit(f"no seed* run folders in {args.runs}")
    # the trainer's and `flockzoo bench`'s one thread: a learned flock's episodes depend on it
    # (files written before this line held torch's own count, 2 on the 2-core machine)
    with torch_threads(SCORING_THREADS):
        results = [one_run(run, args.task) for run in runs]
    print(table(results))
    if args.out:
        args.out.write_text(json.dumps({"task": args.task, "runs": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
