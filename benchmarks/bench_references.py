"""The benchmark's reference scores -> flockzoo/bench/references.json (shipped in the package).

    python benchmarks/bench_references.py [--tasks open bends ...] [--episodes 8] [--seeds 0 1]

Scores, on every task's held-out maps and spawns (flockzoo.bench.run_task): random, zero,
boids, tuned_boids, lookahead_boids at its defaults (weight 0.5, path_lookahead 4 m),
lookahead_boids with its weight and lookahead distance chosen per task, and the field
follower. The choice is a grid search (weight x distance, WEIGHTS x DISTANCES) scored on the
task's *training* maps and spawns only (`run_task(..., training_maps=k)`); the held-out maps
never inform it. The bound scores 1 by definition and is not run.

Each task's result is cached in --cache (one JSON per task, rerun-safe: a cached task is not
run again), so the script resumes after an interruption and several invocations with
disjoint --tasks can run side by side; every invocation rewrites the output from all cached
tasks. The output records this command, the settings and the wall time of each task.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from flockzoo.baselines import make_policy
from flockzoo.bench import SUITE_VERSION, TASKS, get_task, run_task, task_names
from flockzoo.bench.report import finite_json
from flockzoo.bench.scoring import BOOTSTRAP_REPS

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = (0.25, 0.5, 0.75, 1.0)
"""lookahead_boids weights searched."""
DISTANCES = (2.0, 4.0, 6.0)
"""path_lookahead distances [m] searched."""
REFERENCES = ("random", "zero", "boids", "tuned_boids", "lookahead_boids", "field")
"""The scripted references at their defaults (lookahead_boids with path_lookahead 4 m)."""
TUNED = "lookahead_boids_tuned"
"""The label of lookahead_boids with the searched weight and distance."""


def factory(name: str, params: dict[str, Any]) -> Any:
    def build(config: Any, seed: int) -> Any:
        return make_policy(name, config, seed=seed, **params)

    return build


def scored(task: str, name: str, params: dict[str, Any], interface: dict[str, Any], args: Any,
           bar: tqdm, training: int = 0, episodes: int | None = None,
           seeds: tuple[int, ...] | None = None) -> dict[str, Any]:  # fmt: skip
    result = run_task(
        task, factory(name, params), episodes or args.episodes, seeds or tuple(args.seeds),
        interface, bar.update, training_maps=training,
    )  # fmt: skip
    summary = result.summary()
    return {**summary, "scores": [float(s) for s in result.scores()]}


def search(task: str, args: Any, bar: tqdm) -> dict[str, Any]:
    """The lookahead_boids grid on the task's training maps: every cell's mean score, and
    the best (first of equals in grid order)."""
    spec = get_task(task)
    maps = args.search_maps if spec.n_agents < 100 else max(1, args.search_maps // 2)
    grid = []
    for weight in WEIGHTS:
        for distance in DISTANCES:
            row = scored(task, "lookahead_boids", {"lookahead_weight": weight},
                         {"path_lookahead": distance}, args, bar, training=maps,
                         episodes=maps, seeds=(0,))  # fmt: skip
            grid.append({"weight": weight, "distance": distance, "score": row["score"]})
    best = max(grid, key=lambda cell: cell["score"])
    return {"training_maps": maps, "episodes": maps, "seeds": [0], "grid": grid,
            "chosen": {"weight": best["weight"], "distance": best["distance"]},
            "training_score": best["score"]}  # fmt: skip


def run(task: str, args: Any) -> dict[str, Any]:
    spec = TASKS[task]
    maps = args.search_maps if spec.n_agents < 100 else max(1, args.search_maps // 2)
    total = len(WEIGHTS) * len(DISTANCES) * maps + (len(REFERENCES) + 1) * args.episodes * len(
        args.seeds
    )
    start = time.perf_counter()
    out: dict[str, Any] = {"task": spec.to_dict(), "references": {}}
    with tqdm(total=total, desc=f"{task} (n={spec.n_agents})", unit="ep") as bar:
        found = search(task, args, bar)
        out["lookahead_search"] = found
        for name in REFERENCES:
            interface = {"path_lookahead": 4.0} if name == "lookahead_boids" else {}
            out["references"][name] = scored(task, name, {}, interface, args, bar)
        chosen = found["chosen"]
        out["references"][TUNED] = scored(
            task, "lookahead_boids", {"lookahead_weight": chosen["weight"]},
            {"path_lookahead": chosen["distance"]}, args, bar,
        )  # fmt: skip
    out["wall_s"] = time.perf_counter() - start
    return out


def assemble(cache: Path, args: Any, command: str) -> dict[str, Any]:
    """references.json from every cached task, in suite order."""
    tasks: dict[str, Any] = {}
    for name in task_names():
        path = cache / f"{name}.json"
        if path.is_file():
            tasks[name] = json.loads(path.read_text())
    labels = [*REFERENCES, TUNED]
    references: dict[str, Any] = {}
    for label in labels:
        entry: dict[str, Any] = {
            "policy": "lookahead_boids" if label == TUNED else label,
            "tasks": {},
        }
        if label == "lookahead_boids":
            entry["params"] = {"lookahead_weight": 0.5, "path_lookahead": 4.0}
        if label == TUNED:
            entry["params"] = {
                name: {"lookahead_weight": data["lookahead_search"]["chosen"]["weight"],
                       "path_lookahead": data["lookahead_search"]["chosen"]["distance"]}
                for name, data in tasks.items()
            }  # fmt: skip
        for name, data in tasks.items():
            entry["tasks"][name] = data["references"][label]
        references[label] = entry
    headroom = {}
    for name, data in tasks.items():
        best_label = max(data["references"], key=lambda k: data["references"][k]["score"])
        best = data["references"][best_label]["score"]
        headroom[name] = {"best": best_label, "best_score": best, "headroom": 1.0 - best,
                          "needs_learning": 1.0 - best >= 0.05}  # fmt: skip
    return {
        "command": command,
        "suite_version": SUITE_VERSION,
        "episodes": args.episodes,
        "seeds": list(args.seeds),
        "bootstrap_reps": BOOTSTRAP_REPS,
        "bound": {"score": 1.0, "note": "T = T_bound: score 1 by definition, not run"},
        "lookahead_grid": {"weights": list(WEIGHTS), "distances": list(DISTANCES)},
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch thread(s), "
        f"python {platform.python_version()}, torch {torch.__version__}",
        "wall_s": {name: round(data["wall_s"], 1) for name, data in tasks.items()},
        "tasks": {name: data["task"] for name, data in tasks.items()},
        "headroom": headroom,
        "lookahead_search": {name: data["lookahead_search"] for name, data in tasks.items()},
        "references": references,
    }


def markdown(refs: dict[str, Any]) -> str:
    """The tables of docs/benchmark.md from a references.json: the tasks (n, maps,
    max_cycles, headroom), the reference scores and the chosen lookahead settings."""
    lines = ["| task | n | maps (held out) | max_cycles | best scripted | headroom |",
             "|---|---:|---|---:|---|---:|"]  # fmt: skip
    for name, task in refs["tasks"].items():
        room = refs["headroom"][name]
        maps = f"{len(task['eval_maps'])} `{task['scenario']}` seeds" if task["eval_maps"] else (
            f"`{task['scenario']}` (one fixed map)")  # fmt: skip
        flag = "" if room["needs_learning"] else " (does not need learning)"
        lines.append(f"| `{name}` | {task['n_agents']} | {maps} | {task['max_cycles']} | "
                     f"{room['best']} {room['best_score']:.3f} | "
                     f"{100 * room['headroom']:.1f} %{flag} |")  # fmt: skip
    for name, spec in TASKS.items():
        if name in refs["tasks"]:
            continue
        maps = (f"{len(spec.eval_maps)} `{spec.scenario}` seeds" if spec.eval_maps
                else f"`{spec.scenario}` (one fixed map)")  # fmt: skip
        lines.append(f"| `{name}` | {spec.n_agents} | {maps} | {spec.max_cycles} | "
                     "not yet measured | - |")  # fmt: skip
    names = list(refs["tasks"])
    lines += ["", "Mean score [95 % CI] per task:", "",
              "| policy | " + " | ".join(f"`{n}`" for n in names) + " |",
              "|---|" + "---:|" * len(names)]  # fmt: skip
    for label, ref in refs["references"].items():
        cells = []
        for name in names:
            row = ref["tasks"][name]
            cells.append(f"{row['score']:.3f} [{row['score_low']:.2f}, {row['score_high']:.2f}]")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| bound | " + " | ".join("1" for _ in names) + " |")
    lines += ["", "The lookahead settings chosen on the training maps:", "",
              "| task | chosen weight | chosen distance [m] | training-map score |",
              "|---|---:|---:|---:|"]  # fmt: skip
    for name, found in refs["lookahead_search"].items():
        chosen = found["chosen"]
        lines.append(f"| `{name}` | {chosen['weight']} | {chosen['distance']:g} | "
                     f"{found['training_score']:.3f} |")  # fmt: skip
    lines += ["", "Beside the score: the field follower, then the tuned lookahead boids, in each "
              "cell:", "",
              "| task | success | time to goal [s] | bound [s] | "
              "contacts / robot-min |", "|---|---|---|---:|---|"]  # fmt: skip
    field, tuned = refs["references"]["field"]["tasks"], refs["references"][TUNED]["tasks"]
    for name in names:
        a, b = field[name], tuned[name]
        lines.append(f"| `{name}` | {a['success']:.2f}, {b['success']:.2f} | "
                     f"{_num(a['time_to_goal'])}, {_num(b['time_to_goal'])} | "
                     f"{a['time_bound']:.1f} | {a['contacts_per_robot_min']:.1f}, "
                     f"{b['contacts_per_robot_min']:.1f} |")  # fmt: skip
    return "\n".join(lines)


def write_docs(page: Path, refs: dict[str, Any]) -> None:
    """Put the tables between the page's `<!-- begin tasks ... -->` / `<!-- end tasks -->`
    and `<!-- begin references ... -->` / `<!-- end references -->` markers."""
    tables = markdown(refs).split("\n\n")
    text = page.read_text()
    for name, body in (("tasks", tables[0]), ("references", "\n\n".join(tables[1:]))):
        begin = text.index(f"<!-- begin {name}")
        begin = text.index("\n", begin) + 1
        end = text.index(f"<!-- end {name} -->")
        text = text[:begin] + body + "\n\n" + text[end:]
    page.write_text(text)
    print(f"wrote the tables of {page}")


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=task_names(), choices=task_names())
    parser.add_argument("--episodes", type=int, default=8, help="episodes per seed and task")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument(
        "--search-maps", type=int, default=8,
        help="training maps (one episode each, seed 0) per grid cell (half at n >= 100)",
    )  # fmt: skip
    parser.add_argument("--cache", type=Path, default=ROOT / "runs" / "bench_references")
    parser.add_argument("--out", type=Path, default=ROOT / "flockzoo" / "bench" / "references.json")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--markdown", action="store_true", help="print docs/benchmark.md's tables from --out"
    )
    parser.add_argument("--docs", type=Path, help="rewrite the tables of this page from --out")
    args = parser.parse_args(argv)
    if args.docs:
        write_docs(args.docs, json.loads(args.out.read_text()))
        return 0
    if args.markdown:
        print(markdown(json.loads(args.out.read_text())))
        return 0
    torch.set_num_threads(args.threads)
    args.cache.mkdir(parents=True, exist_ok=True)
    settings = {"episodes": args.episodes, "seeds": list(args.seeds),
                "search_maps": args.search_maps, "suite_version": SUITE_VERSION}  # fmt: skip
    for task in args.tasks:
        path = args.cache / f"{task}.json"
        if path.is_file():
            cached = json.loads(path.read_text())
            if cached.get("settings") == settings and cached["task"] == TASKS[task].to_dict():
                print(f"{task}: cached in {path}")
                continue
        data = {**run(task, args), "settings": settings}
        path.write_text(json.dumps(data, indent=1))
        refs = data["references"]
        print(f"{task}: {data['wall_s']:.0f} s; " + ", ".join(
            f"{k} {v['score']:.3f}" for k, v in refs.items()), flush=True)  # fmt: skip
    command = "python benchmarks/bench_references.py " + shlex.join(
        [f"--episodes={args.episodes}", "--seeds", *map(str, args.seeds),
         f"--search-maps={args.search_maps}"]
    )  # fmt: skip
    result = assemble(args.cache, args, command)
    args.out.write_text(json.dumps(finite_json(result), indent=1, allow_nan=False) + "\n")
    missing = [t for t in task_names() if t not in result["tasks"]]
    print(f"wrote {args.out} ({len(result['tasks'])} tasks" + (
        f"; not yet scored: {missing})" if missing else ")"))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
