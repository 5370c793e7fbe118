"""Every shipped policy on the benchmark's flock_v1 tasks, against the references it must beat.

    python benchmarks/rescore_pretrained.py --out runs/pretrained_v1 [--names flock paper_n9] \
        [--cards] [--docs docs/pretrained.md]

Each policy of `flockzoo.pretrained` is scored with `flockzoo bench` (held-out maps and
spawns, 8 episodes x evaluation seeds 0 and 1 per task, the references' episodes) on every
task it can act in: a decentralized policy on all of them, the paper's centralized CNN only
where the task's n is its training n. Then, on the same episodes, its per-episode scores are
paired with boids at its defaults (the strongest scripted reference on most tasks) and with
the field follower (every robot along its own shortest route at full speed, the simplest
controller that reads the field), pooled over the tasks with a bootstrap stratified by task.

Every shipped policy was trained before flock_v1 existed (under flock_v0's reward and
success), so this is how it fares on the task the package now scores. `--cards` writes the
result into each card as `benchmark_v1` (scores per task, the IQM, the paired differences and
a one-line verdict), and `--docs` the table between the markers of docs/pretrained.md. A task
already scored in OUT/NAME is read back, not rerun (`flockzoo bench`'s cache).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from flockzoo import pretrained
from flockzoo.bench.references import reference_scores
from flockzoo.bench.report import run_bench
from flockzoo.bench.scoring import aggregate, paired_difference, rliable
from flockzoo.bench.tasks import get_task, task_names
from flockzoo.specs import BenchSpec

BEGIN = "<!-- begin rescore: python benchmarks/rescore_pretrained.py --docs docs/pretrained.md -->"
END = "<!-- end rescore -->"
REFERENCES = ("boids", "field")
"""The references every shipped policy is paired with (labels of references.json)."""


def tasks_for(name: str) -> list[str]:
    """The tasks policy `name` can act in: all, or those at a centralized actor's n."""
    card = pretrained.card(name)
    if card["actor"]["type"] != "paper":
        return task_names()
    n = int(card["env"]["agents"])
    return [t for t in task_names() if get_task(t).n_agents == n]


def iqm(scores: dict[str, np.ndarray]) -> float:
    """The interquartile mean of the (episodes, tasks) score matrix (rliable's)."""
    _, metrics = rliable()
    return float(metrics.aggregate_iqm(np.stack(list(scores.values()), axis=1)))


def verdict(diffs: dict[str, list[float]]) -> str:
    """One line: which references the policy beats, ties or trails (paired 95 % intervals)."""
    words = []
    for ref, (mean, low, high) in diffs.items():
        state = "above" if low > 0 else "below" if high < 0 else "level with"
        words.append(f"{state} {ref} ({mean:+.3f} [{low:+.3f}, {high:+.3f}])")
    return "on flock_v1's benchmark: " + ", ".join(words)


def rescore(name: str, out: Path, progress: bool) -> dict[str, Any]:
    """Score `name` into OUT/NAME and compare it with the references (module docstring)."""
    tasks = tasks_for(name)
    report = run_bench(
        BenchSpec(
            checkpoint=f"{pretrained.PREFIX}{name}",
            tasks=tasks,
            out=str(out / name),
            plots=False,
            progress=progress,
        )
    )
    mine = {r.task: r.scores() for r in report.results}
    refs = {
        ref: {t: np.asarray(reference_scores(t)[ref], dtype=float) for t in tasks}
        for ref in REFERENCES
    }
    for ref in REFERENCES:
        for t in tasks:
            if refs[ref][t].shape != mine[t].shape:
                raise SystemExit(f"{name} on {t}: episodes do not pair with {ref}'s")
    diffs = {ref: list(paired_difference(mine, refs[ref])) for ref in REFERENCES}
    rows = {r["task"]: r for r in report.rows}
    return {
        "command": f"python benchmarks/rescore_pretrained.py --names {name}",
        "task_version": 1,
        "tasks": {t: {k: v for k, v in rows[t].items() if k != "task"} for t in tasks},
        "iqm": aggregate(report.results),
        "iqm_references": {ref: iqm(refs[ref]) for ref in REFERENCES},
        "paired_score_difference": diffs,
        "verdict": verdict(diffs),
    }


def write_card(name: str, result: dict[str, Any]) -> None:
    """Put `result` into the shipped card of `name` as `benchmark_v1`."""
    path = Path(pretrained.__file__).parent / f"{name}.json"
    card = json.loads(path.read_text())
    card["benchmark_v1"] = result
    path.write_text(json.dumps(card, indent=2, ensure_ascii=False) + "\n")


def table(results: dict[str, dict[str, Any]]) -> str:
    """The markdown table of docs/pretrained.md."""
    lines = [
        "| policy | tasks | IQM [95 % CI] | boids' IQM | vs boids (paired) | vs field follower "
        "(paired) | success | contacts / robot-min |",
        "|---|--:|---|--:|---|---|--:|--:|",
    ]
    for name, r in results.items():
        agg = r["iqm"]
        d = r["paired_score_difference"]
        lines.append(
            f"| `{name}` | {len(r['tasks'])} | {agg['score']:.3f} [{agg['score_low']:.2f}, "
            f"{agg['score_high']:.2f}] | {r['iqm_references']['boids']:.3f} | "
            f"{d['boids'][0]:+.3f} [{d['boids'][1]:+.3f}, {d['boids'][2]:+.3f}] | "
            f"{d['field'][0]:+.3f} [{d['field'][1]:+.3f}, {d['field'][2]:+.3f}] | "
            f"{agg['success']:.2f} | {agg['contacts_per_robot_min']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--names", nargs="+", default=pretrained.names())
    parser.add_argument("--out", type=Path, default=Path("runs/pretrained_v1"))
    parser.add_argument("--cards", action="store_true", help="write benchmark_v1 into the cards")
    parser.add_argument("--docs", type=Path, help="markdown file with the rescore markers")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    results = {name: rescore(name, args.out, not args.no_progress) for name in args.names}
    text = table(results)
    print(text)
    for name, r in results.items():
        print(f"{name}: {r['verdict']}")
        if args.cards:
            write_card(name, r)
    if args.docs is not None:
        doc = args.docs.read_text()
        head, rest = doc.split(BEGIN)
        _, tail = rest.split(END)
        args.docs.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


if __name__ == "__main__":
    main()
