"""The benchmark's reference scores -> flockzoo/bench/references.json (shipped in the package).

    python benchmarks/bench_references.py [--tasks open bends ...] [--episodes 8] [--seeds 0 1]

    python benchmarks/bench_references.py --add-searched [--tasks bends u-turn ...]

Scores, on every task's held-out maps and spawns (flockzoo.bench.run_task): random, zero,
boids, tuned_boids, lookahead_boids at its defaults (weight 0.5, path_lookahead 4 m),
lookahead_boids with its weight and lookahead distance chosen per task, and the field
follower. The choice is a grid search (weight x distance, WEIGHTS x DISTANCES) scored on the
task's *training* maps and spawns only (`run_task(..., training_maps=k)`); the held-out maps
never inform it. The bound scores 1 by definition and is not run.

`boids_searched` is boids with its five gains searched on the task's training maps by
`benchmarks/gain_search.py --law constant` (evolution strategies, thousands of training
episodes: the strongest tuned boids we have), read from `--searched`/`<task>_constant.json`
for the tasks that have one. A full run scores it with the others; `--add-searched` scores
only it, into the existing --out (on that file's episodes and seeds), and updates the headroom,
so a new search does not rerun every reference.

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

import numpy as np
import torch
from tqdm import tqdm

from flockzoo.baselines import BoidsParams, make_policy
from flockzoo.bench import SUITE_VERSION, TASKS, get_task, run_task, task_names
from flockzoo.bench.report import finite_json
from flockzoo.bench.scoring import BOOTSTRAP_REPS
from flockzoo.bench.tasks import NO_LEARNING_HEADROOM

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # gain_search, a sibling script
WEIGHTS = (0.25, 0.5, 0.75, 1.0)
"""lookahead_boids weights searched."""
DISTANCES = (2.0, 4.0, 6.0)
"""path_lookahead distances [m] searched."""
REFERENCES = ("random", "zero", "boids", "tuned_boids", "lookahead_boids", "field")
"""The scripted references at their defaults (lookahead_boids with path_lookahead 4 m)."""
TUNED = "lookahead_boids_tuned"
"""The label of lookahead_boids with the searched weight and distance."""
SEARCHED = "boids_searched"
"""The label of boids at the gains gain_search.py found on the task's training maps."""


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


def searched(task: str, directory: Path) -> dict[str, Any] | None:
    """The boids parameters gain_search.py's constant law found on `task`'s training maps
    (`directory/<task>_constant.json`), with where they came from; None without a search."""
    path = directory / f"{task}_constant.json"
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    if data["args"]["law"] != "constant" or data["args"]["task"] != task:
        raise SystemExit(f"{path}: a {data['args']['law']} law searched on "
                         f"{data['args']['task']!r}, not the constant law on {task!r}")  # fmt: skip
    from gain_search import boids_params  # imported here: it brings the trainer's modules

    config = TASKS[task].config()
    source = path.resolve().relative_to(ROOT) if path.resolve().is_relative_to(ROOT) else path
    return {"params": boids_params(np.asarray(data["theta"]), config),
            "source": str(source), "command": data["command"]}  # fmt: skip


def run(task: str, args: Any) -> dict[str, Any]:
    spec = TASKS[task]
    maps = args.search_maps if spec.n_agents < 100 else max(1, args.search_maps // 2)
    gains = searched(task, args.searched)
    rows = len(REFERENCES) + 1 + (gains is not None)
    total = len(WEIGHTS) * len(DISTANCES) * maps + rows * args.episodes * len(args.seeds)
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
        if gains is not None:
            out["searched"] = gains
            out["references"][SEARCHED] = scored(task, "boids", gains["params"], {}, args, bar)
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
    found = {name: data["searched"] for name, data in tasks.items() if "searched" in data}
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
    if found:
        references[SEARCHED] = {
            "policy": "boids", "params": found,
            "tasks": {name: tasks[name]["references"][SEARCHED] for name in found},
        }  # fmt: skip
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
        "headroom": headrooms(references),
        "lookahead_search": {name: data["lookahead_search"] for name, data in tasks.items()},
        "references": references,
    }


def headrooms(references: dict[str, Any]) -> dict[str, Any]:
    """Per task: the best reference (highest mean score), its score, 1 - it (the headroom)
    and whether that is NO_LEARNING_HEADROOM or more."""
    best: dict[str, tuple[str, float]] = {}
    for label, ref in references.items():
        for name, row in ref["tasks"].items():
            if name not in best or row["score"] > best[name][1]:
                best[name] = (label, row["score"])
    return {name: {"best": label, "best_score": score, "headroom": 1.0 - score,
                   "needs_learning": 1.0 - score >= NO_LEARNING_HEADROOM}
            for name, (label, score) in best.items()}  # fmt: skip


def add_searched(args: Any, command: str) -> int:
    """`--add-searched`: boids at each of --tasks' searched gains into --out (its episodes and
    seeds), the headroom updated; the other references stay as they are."""
    refs = json.loads(args.out.read_text())
    args.episodes, args.seeds = refs["episodes"], refs["seeds"]
    entry = refs["references"].setdefault(SEARCHED, {"policy": "boids", "params": {}, "tasks": {}})
    gains = {t: g for t in args.tasks
             if t in refs["tasks"] and (g := searched(t, args.searched)) is not None}  # fmt: skip
    if not gains:
        raise SystemExit(f"no task of {args.tasks} has both a row in {args.out} and a search in "
                         f"{args.searched}")  # fmt: skip
    with tqdm(total=len(gains) * args.episodes * len(args.seeds), desc=SEARCHED, unit="ep") as bar:
        for task, task_gains in gains.items():
            entry["params"][task] = task_gains
            entry["tasks"][task] = scored(task, "boids", task_gains["params"], {}, args, bar)
    entry["command"] = command
    order = list(refs["tasks"])
    entry["params"] = {t: entry["params"][t] for t in order if t in entry["params"]}
    entry["tasks"] = {t: entry["tasks"][t] for t in order if t in entry["tasks"]}
    refs["headroom"] = headrooms(refs["references"])
    args.out.write_text(json.dumps(finite_json(refs), indent=1, allow_nan=False) + "\n")
    for task in gains:
        row, room = entry["tasks"][task], refs["headroom"][task]
        print(f"{task}: {SEARCHED} {row['score']:.3f} ({_num(row['time_to_goal'])} s); "
              f"best {room['best']} {room['best_score']:.3f}")  # fmt: skip
    print(f"wrote {args.out}")
    return 0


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
            row = ref["tasks"].get(name)
            if row is None:
                cells.append("-")
                continue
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
    if SEARCHED in refs["references"]:
        found = refs["references"][SEARCHED]["params"]
        gains = list(next(iter(found.values()))["params"]) if found else []
        defaults = BoidsParams()
        lines += ["", "The boids gains searched on the training maps (`boids_searched`; boids' "
                  "defaults in the first row):", "",
                  "| task | " + " | ".join(f"`{g}`" for g in gains) + " |",
                  "|---|" + "---:|" * len(gains),
                  "| (defaults) | " + " | ".join(f"{getattr(defaults, g):.2f}" for g in gains)
                  + " |"]  # fmt: skip
        for name, row in found.items():
            values = " | ".join(f"{row['params'][g]:.2f}" for g in gains)
            lines.append(f"| `{name}` | {values} |")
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
    parser.add_argument("--searched", type=Path, default=ROOT / "docs" / "runs" / "gain_search",
                        help="gain_search.py's results (<task>_constant.json)")  # fmt: skip
    parser.add_argument(
        "--add-searched",
        action="store_true",
        help=f"score only {SEARCHED} (of --tasks) into the existing --out",
    )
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
    if args.add_searched:
        return add_searched(args, "python benchmarks/bench_references.py " + shlex.join(
            sys.argv[1:] if argv is None else argv))  # fmt: skip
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
