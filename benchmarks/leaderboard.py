"""The benchmark's leaderboard: a learner recipe trained on a task's training maps for several
seeds, each run scored on the task's held-out maps and spawns -> JSON rows and a markdown table.

    python benchmarks/leaderboard.py --recipe ddpg --tasks open bends generalization-9 \
        --seeds 0 1 2 3 4 --runs /tmp/lb_runs [--jobs 2]   # its table: RUNS/leaderboard.json
    python benchmarks/leaderboard.py --docs docs/benchmark.md    # the full table from --out

    python benchmarks/leaderboard.py --recipe benchmarl-ippo benchmarl-mappo benchmarl-maddpg \
        benchmarl-masac benchmarl-iddpg --tasks open      # BenchMARL's algorithms
    python benchmarks/leaderboard.py --assemble --recipe all && \
        python benchmarks/leaderboard.py --docs docs/benchmark.md    # every recipe's rows

The `ddpg` recipe trains through the command line (`python -m flockzoo.cli train ...`, a
subprocess run from this checkout, so this checkout's code trains) and the run is scored
through `python -m flockzoo.cli bench --checkpoint RUN`: what a reader reproducing a row runs.
A `benchmarl-ALGORITHM` recipe runs each cell as `python benchmarks/leaderboard.py --cell ...`
in a fresh process (BenchMARL's `Experiment` on the task built from the TaskSpec, at the ddpg
row's 4,000 frames; the final deterministic policy scored with `flockzoo.bench.score`), so a
crash or BenchMARL's global state cannot reach the next cell. A
procedural task trains with the env option `map_seeds="train"` (fresh training maps, seeds
below the held-out ones); `open` has one map and trains on it (its scored spawns are held
out). Every run is scored on the same episodes as the shipped references (references.json's
episodes and evaluation seeds).

Per task the row pools every seed's episodes: the mean score with its 95 % bootstrap interval,
success, time to goal and contacts as `flockzoo.bench` computes them, plus the spread across
training seeds (the lowest and highest per-seed mean score); across tasks, the IQM of the
pooled episodes (stratified bootstrap). Each (task, seed) is cached as one JSON in --cache, so
a rerun skips the done ones and several invocations can share a cache; the output records the
command and the wall time of every run.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from tqdm import tqdm

from flockzoo.bench import (
    TASKS,
    TaskResult,
    TaskSpec,
    aggregate,
    get_task,
    load_references,
    score,
)
from flockzoo.bench.report import finite_json

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "runs" / "leaderboard"
"""Where the leaderboard's data lives: the rows and one small JSON per run (no checkpoints)."""
REGION = "leaderboard"
"""The marked region of the docs page: `<!-- begin leaderboard ... -->` to
`<!-- end leaderboard -->`."""


@dataclass(frozen=True)
class Recipe:
    """A learner's training command for one task and seed, and the budget a row states."""

    name: str
    epochs: int
    steps_per_epoch: int
    budget: str
    """One line: what the recipe runs (the row's budget)."""
    flags: tuple[str, ...] = ()
    """More `flockzoo train` flags of the recipe (its models, when not the defaults)."""

    @property
    def frames(self) -> int:
        """Env steps of one world per run (a cached cell of another budget is not reused)."""
        return self.epochs * self.steps_per_epoch

    def train_args(self, task: TaskSpec, seed: int, run: Path) -> list[str]:
        """`flockzoo train`'s arguments: the task's map family, n, episode length and options,
        on its training maps only."""
        args = ["--agents", str(task.n_agents), "--epochs", str(self.epochs),
                "--steps-per-epoch", str(self.steps_per_epoch), "--seed", str(seed),
                "--scenario", task.scenario, "--max-cycles", str(task.max_cycles),
                "--env-option", f"version={task.version}"]  # fmt: skip
        for key, value in task.env_options.items():
            args += ["--env-option", f"{key}={json.dumps(value)}"]
        if task.seeded:
            args += ["--env-option", "map_seeds=train"]
        return [*args, *self.flags, "--no-progress", "--out", str(run)]


FRAMES = 4000
"""Frames per run of every recipe: the ddpg row's 4 epochs x 1,000 env steps of one world."""
GAMMA = 0.999
"""The BenchMARL rows' discount: `flockzoo train`'s (the ddpg row's), a horizon of 1,000 steps,
the tasks' episode length (docs/training.md, "The discount"); BenchMARL's 0.99 sees 100."""
TRANSITIONS_PER_FRAME = 32
"""Off-policy: sampled transitions per collected frame, as `flockzoo train` (1 update of 32 per
step)."""


@dataclass(frozen=True)
class BenchmarlRecipe:
    """A BenchMARL algorithm at the ddpg row's budget: BenchMARL's `Experiment`, default MLP
    actor and critic and default algorithm config, on the task built from its TaskSpec.

    One world per collector (frames = env steps, as the ddpg row, and a fresh training map
    per episode: the worlds of one env share a map, docs/training.md), batches of
    `frames_per_batch` frames so a run has several iterations.
    """

    name: str
    algorithm: str
    """A key of `flockzoo.integrations.benchmarl.ALGORITHMS`."""
    frames: int = FRAMES
    frames_per_batch: int = 500
    worlds: int = 1

    @property
    def budget(self) -> str:
        """One line: what the recipe runs (the row's budget)."""
        return (
            f"BenchMARL 1.5.2 {self.algorithm.upper()}, default MLPs and algorithm config: "
            f"{self.frames:,} frames ({self.worlds} world x {self.frames // self.worlds:,} env "
            f"steps), batches of {self.frames_per_batch}, gamma {GAMMA}, lr 3e-4"
        )

    def task_config(self, task: TaskSpec) -> dict[str, Any]:
        """The BenchMARL task config (`FlockzooTaskConfig` fields) of the suite's task: its
        n, scenario, episode length, version and options; a procedural task on its training
        maps (`map_seeds="train"`); flock_v1's learning reward as it comes (offset 0, scale
        1, what `flockzoo train` learns from)."""
        options: dict[str, Any] = {"version": task.version, **task.env_options}
        if task.seeded:
            options["map_seeds"] = "train"
        return {"n_agents": task.n_agents, "scenario": task.scenario,
                "max_cycles": task.max_cycles, "reward_offset": 0.0, "reward_scale": 1.0,
                "gamma": GAMMA, "env_options": options}  # fmt: skip

    def overrides(self, folder: Path) -> dict[str, Any]:
        """ExperimentConfig fields changed from BenchMARL's defaults, and why: the budget
        (BenchMARL's batches of 6,000 frames from 10 worlds would be one iteration); gamma
        (GAMMA) and lr 3e-4 (`flockzoo train`'s; BenchMARL's 5e-5 is meant for millions of
        frames); off-policy TRANSITIONS_PER_FRAME sampled transitions per frame; on-policy
        BenchMARL's own ratio, 3 passes over each batch in minibatches of a fifth (its
        6,000 / 400 x 45); its evaluation, JSON and checkpoints off (`flockzoo.bench` scores
        the final policy); CSV logs in `folder`."""
        batch, minibatch = self.frames_per_batch, max(1, self.frames_per_batch // 5)
        return {
            "max_n_frames": self.frames, "gamma": GAMMA, "lr": 3e-4,
            "off_policy_collected_frames_per_batch": batch,
            "off_policy_n_envs_per_worker": self.worlds,
            "off_policy_n_optimizer_steps": batch * TRANSITIONS_PER_FRAME // 128,
            "off_policy_train_batch_size": 128,
            "on_policy_collected_frames_per_batch": batch,
            "on_policy_n_envs_per_worker": self.worlds,
            "on_policy_minibatch_size": minibatch,
            "on_policy_n_minibatch_iters": 3 * batch // minibatch,
            "evaluation": False, "create_json": False, "checkpoint_at_end": False,
            "save_folder": str(folder),
        }  # fmt: skip

    def cell_args(
        self, task: TaskSpec, seed: int, runs: Path, settings: dict[str, Any]
    ) -> list[str]:
        """This script's arguments that run the one cell in a fresh process."""
        args = ["--cell", "--recipe", self.name, "--tasks", task.name, "--seeds", str(seed),
                "--episodes", str(settings["episodes"]),
                "--eval-seeds", *map(str, settings["seeds"]), "--runs", str(runs)]  # fmt: skip
        if self.frames != FRAMES:
            args += ["--frames", str(self.frames)]
        return args


def benchmarl_recipe(algorithm: str, frames: int = FRAMES) -> BenchmarlRecipe:
    """The recipe `benchmarl-ALGORITHM` at `frames` (batches of 500, or of half a run when
    that is shorter: at least two iterations)."""
    return BenchmarlRecipe(f"benchmarl-{algorithm}", algorithm, frames, min(500, frames // 2))


def train_recipe(
    name: str,
    critic: str,
    epochs: int = 4,
    budget: str = "the README quickstart budget",
    algorithm: str = "ddpg",
    *,
    lr_actor: float,
    noise_sigma_end: float | None = None,
    horizon: tuple[float, float] | None = None,
) -> Recipe:
    """`flockzoo train` with the shared actor, `critic` and `algorithm` (named even where it is
    the default, so a recipe means the same run under any default), `epochs` epochs of 1,000
    steps, the actor's learning rate `lr_actor` (named, like the algorithm); with
    `noise_sigma_end`, the exploration noise's final std (that value for the whole run when it
    equals the start's, 0.2: no annealing); with `horizon` = (gamma, tau), the discount and the
    targets' Polyak factor (the critic's horizon, docs/training.md)."""
    flags = ("--critic", critic, "--algorithm", algorithm, "--lr-actor", repr(lr_actor))
    settings = f" with actor learning rate {lr_actor:g}"
    if noise_sigma_end is not None:
        flags += ("--noise-sigma-end", repr(noise_sigma_end))
        settings += f" and exploration noise ending at {noise_sigma_end:g}"
    if horizon is not None:
        flags += ("--gamma", repr(horizon[0]), "--tau", repr(horizon[1]))
        settings += f", discount {horizon[0]:g} and Polyak factor {horizon[1]:g}"
    return Recipe(
        name=name,
        epochs=epochs,
        steps_per_epoch=1000,
        budget=f"flockzoo train with the shared actor and the {critic} critic"
        f" under {algorithm.upper()}{settings} at {budget}: {epochs} epochs x 1,000 steps",
        flags=flags,
    )


def long_recipe(
    name: str,
    algorithm: str,
    *,
    lr_actor: float,
    noise_sigma_end: float | None = None,
    horizon: tuple[float, float] | None = None,
) -> Recipe:
    """`train_recipe` with the default centralized critic at five times the quickstart budget
    (20 epochs), where a recipe shows whether it holds what it learned."""
    return train_recipe(
        name, "centralized", 20, "five times the quickstart budget", algorithm,
        lr_actor=lr_actor, noise_sigma_end=noise_sigma_end, horizon=horizon,
    )  # fmt: skip


RECIPES: dict[str, Recipe | BenchmarlRecipe] = {
    # every recipe names its algorithm and the actor's learning rate, so that it means the same
    # runs whatever the trainer's defaults (DDPG at 3e-4 until config schema 4)
    "ddpg": train_recipe("ddpg", "decentralized", lr_actor=3e-4),
    **{
        f"ddpg-{c}": train_recipe(f"ddpg-{c}", c, lr_actor=3e-4)
        for c in ("centralized", "grid", "team")
    },
    "ddpg-centralized-long": long_recipe("ddpg-centralized-long", "ddpg", lr_actor=3e-4),
    "td3-centralized": train_recipe(
        "td3-centralized", "centralized", algorithm="td3", lr_actor=3e-4
    ),
    "td3-centralized-long": long_recipe("td3-centralized-long", "td3", lr_actor=3e-4),
    "td3-centralized-lr1e-4": train_recipe(
        "td3-centralized-lr1e-4", "centralized", algorithm="td3", lr_actor=1e-4
    ),
    # the default recipe with the decentralized critic: what the centralized critic's grid adds
    "td3-decentralized-lr1e-4": train_recipe(
        "td3-decentralized-lr1e-4", "decentralized", algorithm="td3", lr_actor=1e-4
    ),
    "td3-centralized-lr1e-4-long": long_recipe("td3-centralized-lr1e-4-long", "td3", lr_actor=1e-4),
    "td3-centralized-lr1e-4-noise-long": long_recipe(
        "td3-centralized-lr1e-4-noise-long", "td3", lr_actor=1e-4, noise_sigma_end=0.2
    ),
    # the critic's horizon held at 20 steps (gamma 0.95) and reached by the sixth epoch (tau
    # 0.02) instead of growing through the run (docs/training.md)
    "td3-centralized-lr1e-4-g0.95-long": long_recipe(
        "td3-centralized-lr1e-4-g0.95-long", "td3", lr_actor=1e-4, horizon=(0.95, 0.02)
    ),
    **{
        f"benchmarl-{a}": benchmarl_recipe(a) for a in ("ippo", "mappo", "maddpg", "masac", "iddpg")
    },
}


def check_task(task: TaskSpec) -> None:
    """Refuse a task whose training maps `map_seeds="train"` cannot draw (a route filter)."""
    if task.min_route_ratio > 1.0:
        raise SystemExit(
            f"task {task.name!r} trains only on the maps meeting its route filter "
            f"(min_route_ratio {task.min_route_ratio}); the env's map_seeds='train' does not "
            "apply it, so this script does not train on it"
        )


def python_command(module_args: Sequence[str]) -> list[str]:
    """`python -m flockzoo.cli ...` with this interpreter (run from ROOT: ROOT's code)."""
    return [sys.executable, "-m", "flockzoo.cli", *module_args]


def finished_epochs(run: Path) -> int:
    """Epochs a run folder's metrics.csv records (0 without one)."""
    path = run / "metrics.csv"
    if not path.is_file():
        return 0
    with open(path, newline="") as handle:
        return sum(1 for _ in csv.DictReader(handle))


def run_logged(command: list[str], log: Path, env: dict[str, str] | None = None) -> float:
    """Run `command` from ROOT with its output in `log`; its wall time [s]. A failure raises
    with the log's tail."""
    start = time.perf_counter()
    with open(log, "w") as out:
        done = subprocess.run(command, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env)
    if done.returncode:
        tail = log.read_text()[-2000:]
        raise RuntimeError(f"{shlex.join(command)} failed ({done.returncode}):\n{tail}")
    return time.perf_counter() - start


def run_folder(runs: Path, recipe: Recipe | BenchmarlRecipe, task: TaskSpec, seed: int) -> Path:
    """The run folder of one (recipe, task, seed) under `runs` (checkpoints, logs, cell.json)."""
    return runs / recipe.name / task.name / f"seed{seed}"


def write_json(path: Path, data: dict[str, Any]) -> None:
    """`data` as strict JSON (NaN as null) at `path`, through a temporary file renamed into
    place, so a reader never sees half a record."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(finite_json(data), indent=1, allow_nan=False))
    tmp.replace(path)


def train(recipe: Recipe, task: TaskSpec, seed: int, run: Path) -> dict[str, Any]:
    """Train the run (or resume it, or find it done); its command, frames and wall time
    (metrics.csv's `wall_time`, the trainer's own clock across sessions)."""
    args = recipe.train_args(task, seed, run)
    done = finished_epochs(run)
    if done < recipe.epochs:
        if done:  # an interrupted run goes on from its last checkpoint
            command = python_command(["train", "--resume", str(run)])
        else:
            command = python_command(["train", *args])
        run.parent.mkdir(parents=True, exist_ok=True)
        run_logged(command, run.parent / f"{run.name}.train.log")
    with open(run / "metrics.csv", newline="") as handle:
        last = list(csv.DictReader(handle))[-1]
    return {
        "command": "flockzoo train " + shlex.join(args),
        "frames": int(float(last["frames"])),
        "robot_steps": int(float(last["frames"])) * task.n_agents,
        "wall_s": round(float(last["wall_time"]), 1),
    }


def bench(task: TaskSpec, run: Path, episodes: int, seeds: Sequence[int]) -> dict[str, Any]:
    """Score the run's best checkpoint on the task's held-out maps and spawns; the command,
    its wall time and the episode records."""
    out = run / "bench"
    args = ["--checkpoint", str(run), "--tasks", task.name, "--episodes", str(episodes),
            "--seeds", *map(str, seeds), "--out", str(out), "--no-plots",
            "--no-progress"]  # fmt: skip
    wall = run_logged(python_command(["bench", *args]), run.parent / f"{run.name}.bench.log")
    records = json.loads((out / "scores.json").read_text())["records"][task.name]
    return {"command": "flockzoo bench " + shlex.join(args), "wall_s": round(wall, 1),
            "records": records}  # fmt: skip


def benchmarl_cell(recipe: BenchmarlRecipe, task: TaskSpec, seed: int, runs: Path,
                   settings: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    """Train and score one BenchMARL run in a fresh process (`--cell`): a crash, or the global
    state BenchMARL and torchrl leave behind, cannot reach the next cell; its train and bench
    records."""
    run = run_folder(runs, recipe, task, seed)
    run.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, str(Path(__file__).resolve()), *recipe.cell_args(task, seed, runs,
               settings)]  # fmt: skip
    # this checkout's flockzoo, whichever one the interpreter has installed (a script's
    # sys.path starts at benchmarks/, not at ROOT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT),
           os.environ.get("PYTHONPATH")]))}  # fmt: skip
    run_logged(command, run.parent / f"{run.name}.cell.log", env)
    return json.loads((run / "cell.json").read_text())


def run_benchmarl(recipe: BenchmarlRecipe, task: TaskSpec, seed: int, runs: Path,
                  settings: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    """The `--cell` process: train with BenchMARL's runner, score the final deterministic policy
    with `flockzoo.bench.score` on the held-out episodes, write run/cell.json."""
    import torch

    torch.set_num_threads(1)
    from flockzoo.integrations import benchmarl as bm  # before benchmarl: its torchrl shim

    run = run_folder(runs, recipe, task, seed)
    (run / "benchmarl").mkdir(parents=True, exist_ok=True)
    task_config = recipe.task_config(task)
    overrides = recipe.overrides(run / "benchmarl")
    flocking: Any = bm.FlockzooTask.FLOCKING  # an enum member (mypy reads its `= None`)
    spec = flocking.get_task(task_config)
    config = bm.experiment_config(**overrides)
    experiment = bm.make_experiment(recipe.algorithm, spec, seed=seed, config=config)
    start = time.perf_counter()
    experiment.run()
    train_wall = time.perf_counter() - start
    if experiment.total_frames != recipe.frames:
        raise RuntimeError(f"{recipe.name} collected {experiment.total_frames} frames, "
                           f"not {recipe.frames}")  # fmt: skip
    start = time.perf_counter()
    result = score(bm.as_policy(experiment), tasks=[task], episodes=settings["episodes"],
                   seeds=settings["seeds"]).results[0]  # fmt: skip
    data = {
        "train": {"command": "python benchmarks/leaderboard.py "
                  + shlex.join(recipe.cell_args(task, seed, runs, settings)),
                  "frames": experiment.total_frames,
                  "robot_steps": experiment.total_frames * task.n_agents,
                  "wall_s": round(train_wall, 1), "iterations": experiment.n_iters_performed,
                  "task_config": task_config, "experiment_overrides": overrides},
        "bench": {"command": f"flockzoo.bench.score(as_policy(experiment), tasks=[{task.name!r}], "
                  f"episodes={settings['episodes']}, seeds={list(settings['seeds'])})",
                  "wall_s": round(time.perf_counter() - start, 1), "records": result.episodes},
    }  # fmt: skip
    write_json(run / "cell.json", data)
    return data


def produce(recipe: Recipe | BenchmarlRecipe, task: TaskSpec, seed: int, runs: Path,
            settings: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    """One run's train and bench records: `flockzoo train` + `flockzoo bench`, or a BenchMARL
    cell process."""
    if isinstance(recipe, BenchmarlRecipe):
        return benchmarl_cell(recipe, task, seed, runs, settings)
    run = run_folder(runs, recipe, task, seed)
    trained = train(recipe, task, seed, run)
    return {"train": trained, "bench": bench(task, run, settings["episodes"], settings["seeds"])}


def cell(recipe: Recipe | BenchmarlRecipe, task: TaskSpec, seed: int, runs: Path,
         settings: dict[str, Any], cache: Path) -> dict[str, Any]:  # fmt: skip
    """One (task, seed): trained and scored, or read back from its cache file (same
    settings, task and budget)."""
    path = cache / recipe.name / task.name / f"seed{seed}.json"
    if path.is_file():
        data = json.loads(path.read_text())
        if (data["settings"] == settings and data["task"] == task.to_dict()
                and data["train"]["frames"] == recipe.frames):  # fmt: skip
            return data
    done = produce(recipe, task, seed, runs, settings)
    data = {"recipe": recipe.name, "task": task.to_dict(), "seed": seed,
            "run": str(run_folder(runs, recipe, task, seed)), "settings": settings,
            **done}  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, data)
    return data


def episodes_of(records: list[dict[str, Any]]) -> list[dict[str, float]]:
    """Stored episode records with null read back as NaN."""
    return [{k: math.nan if v is None else float(v) for k, v in r.items()} for r in records]


def board(cells: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The leaderboard from cached cells (any recipe, task and seed): one row per (recipe,
    task) pooling its seeds' episodes, with the spread of the per-seed mean scores and the
    runs' budgets, and after each recipe's rows its IQM row across its tasks."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for data in cells:
        groups.setdefault((data["recipe"], data["task"]["name"]), []).append(data)
    references = load_references().get("headroom", {})
    rows: list[dict[str, Any]] = []
    pooled: dict[str, list[TaskResult]] = {}
    for (recipe, name), group in sorted(groups.items(), key=lambda g: _order(*g[0])):
        group = sorted(group, key=lambda d: d["seed"])
        per_seed = [TaskResult(name, episodes_of(d["bench"]["records"])) for d in group]
        result = TaskResult(name, [e for r in per_seed for e in r.episodes])
        pooled.setdefault(recipe, []).append(result)
        seed_scores = [float(r.scores().mean()) for r in per_seed]
        best = references.get(name)
        rows.append({
            "recipe": recipe, "task": name, "n_agents": group[0]["task"]["n_agents"],
            "seeds": [d["seed"] for d in group], **result.summary(),
            "seed_score_min": min(seed_scores), "seed_score_max": max(seed_scores),
            "seed_scores": seed_scores,
            "robot_steps": [d["train"]["robot_steps"] for d in group],
            "train_wall_s": [d["train"]["wall_s"] for d in group],
            "bench_wall_s": [d["bench"]["wall_s"] for d in group],
            "train_command": group[0]["train"]["command"],
            "bench_command": group[0]["bench"]["command"],
            "best_scripted": None if best is None else best["best"],
            "best_scripted_score": None if best is None else best["best_score"],
        })  # fmt: skip
    out: list[dict[str, Any]] = []
    for recipe, results in pooled.items():  # each recipe's rows, then its IQM
        out += [row for row in rows if row["recipe"] == recipe]
        out.append({"recipe": recipe, "task": "IQM", "tasks": [r.task for r in results],
                    **aggregate(results)})  # fmt: skip
    return {"rows": out}


def _order(recipe: str, task: str) -> tuple[int, str, int]:
    recipes, names = list(RECIPES), list(TASKS)
    known = recipes.index(recipe) if recipe in recipes else len(recipes)
    return known, recipe, names.index(task) if task in names else len(names)


def markdown(data: dict[str, Any]) -> str:
    """The leaderboard table of docs/benchmark.md: one row per (recipe, task), then the IQM."""
    lines = ["| recipe | task | n | training seeds | score [95 % CI] | per-seed score (min, max) "
             "| success | time to goal [s] | contacts / robot-min | best scripted | "
             "robot steps per run | training wall per run [s] |",
             "|---|---|---:|---|---|---|---:|---:|---:|---|---:|---|"]  # fmt: skip
    for row in data["rows"]:
        ci = f"{row['score']:.3f} [{row['score_low']:.2f}, {row['score_high']:.2f}]"
        if row["task"] == "IQM":
            tasks = ", ".join(f"`{t}`" for t in row["tasks"])
            lines.append(f"| {row['recipe']} | IQM over {tasks} | | | {ci} | | "
                         f"{row['success']:.2f} | {_num(row['time_to_goal'])} | "
                         f"{row['contacts_per_robot_min']:.1f} | | | |")  # fmt: skip
            continue
        best = ("-" if row["best_scripted"] is None
                else f"{row['best_scripted']} {row['best_scripted_score']:.3f}")  # fmt: skip
        walls = row["train_wall_s"]
        lines.append(
            f"| {row['recipe']} | `{row['task']}` | {row['n_agents']} | "
            f"{' '.join(map(str, row['seeds']))} | {ci} | {row['seed_score_min']:.3f}, "
            f"{row['seed_score_max']:.3f} | {row['success']:.2f} | {_num(row['time_to_goal'])} "
            f"| {row['contacts_per_robot_min']:.1f} | {best} | {max(row['robot_steps']):,} | "
            f"{min(walls):.0f} to {max(walls):.0f} |"
        )
    return "\n".join(lines)


def _num(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.1f}"


def write_region(page: Path, body: str, name: str = REGION) -> None:
    """Put `body` between the page's `<!-- begin NAME ... -->` line and `<!-- end NAME -->`."""
    text = page.read_text()
    begin = text.index(f"<!-- begin {name}")
    begin = text.index("\n", begin) + 1
    end = text.index(f"<!-- end {name} -->")
    page.write_text(text[:begin] + body + "\n\n" + text[end:])
    print(f"wrote the {name} table of {page}")


def run_cells(jobs: Sequence[Callable[[], dict[str, Any]]], workers: int) -> list[dict[str, Any]]:
    """Run the cells, `workers` at a time (each cell's work is in subprocesses), with a
    progress bar; a failed cell is reported and the others go on."""
    done: list[dict[str, Any]] = []
    with tqdm(total=len(jobs), desc="leaderboard", unit="run") as bar, ThreadPoolExecutor(
        workers
    ) as pool:  # fmt: skip
        for future in [pool.submit(job) for job in jobs]:
            try:
                done.append(future.result())
            except RuntimeError as error:
                tqdm.write(f"a run failed: {error}")
            bar.update(1)
    return done


def chosen_recipes(names: Sequence[str], frames: int | None) -> list[Recipe | BenchmarlRecipe]:
    """The recipes named (`all`: every one), the BenchMARL ones at `frames` when given."""
    recipes = [RECIPES[n] for n in (list(RECIPES) if "all" in names else dict.fromkeys(names))]
    if frames is None:
        return recipes
    benchmarl = [r for r in recipes if isinstance(r, BenchmarlRecipe)]
    if len(benchmarl) < len(recipes):
        raise SystemExit("--frames sets the budget of the BenchMARL recipes only")
    out: list[Recipe | BenchmarlRecipe] = [benchmarl_recipe(r.algorithm, frames) for r in benchmarl]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipe", nargs="+", default=["ddpg"], choices=[*RECIPES, "all"],
                        help="recipes (all: every one)")  # fmt: skip
    parser.add_argument("--tasks", nargs="+", default=["open", "bends", "generalization-9"],
                        choices=list(TASKS))  # fmt: skip
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                        help="training seeds")  # fmt: skip
    refs = load_references()
    parser.add_argument("--episodes", type=int, default=refs["episodes"],
                        help="scored episodes per evaluation seed (the references')")  # fmt: skip
    parser.add_argument("--eval-seeds", type=int, nargs="+", default=refs["seeds"],
                        help="evaluation seeds (the references')")  # fmt: skip
    parser.add_argument("--runs", type=Path, default=Path("/tmp/lb_runs"),
                        help="run folders (checkpoints: outside the repository)")  # fmt: skip
    parser.add_argument("--cache", type=Path, default=OUT / "cells", help="one JSON per run")
    parser.add_argument("--out", type=Path, help="the table's JSON (default: "
                        f"{OUT.relative_to(ROOT)}/leaderboard.json for --recipe all, the full "
                        "table; RUNS/leaderboard.json for a selection, so a partial table "
                        "never replaces it)")  # fmt: skip
    parser.add_argument("--jobs", type=int, default=1, help="runs trained side by side")
    parser.add_argument("--frames", type=int, help=f"BenchMARL recipes' frames per run "
                        f"(default {FRAMES:,}, the ddpg row's; less: tests, sizing)")  # fmt: skip
    parser.add_argument("--cell", action="store_true", help="internal: train and score one "
                        "BenchMARL run in this process (each cell's subprocess)")  # fmt: skip
    parser.add_argument("--assemble", action="store_true",
                        help="train nothing: write --out from the cached runs")  # fmt: skip
    parser.add_argument("--docs", type=Path, help="rewrite the leaderboard table of this page "
                        "from --out")  # fmt: skip
    args = parser.parse_args(argv)
    if args.out is None:
        full = "all" in args.recipe or args.docs
        args.out = OUT / "leaderboard.json" if full else args.runs / "leaderboard.json"
    if args.docs:
        write_region(args.docs, markdown(json.loads(args.out.read_text())))
        return 0
    recipes = chosen_recipes(args.recipe, args.frames)
    tasks = [get_task(name) for name in args.tasks]
    for task in tasks:
        check_task(task)
    settings = {"episodes": args.episodes, "seeds": list(args.eval_seeds)}
    if args.cell:
        recipe = recipes[0]
        if len(recipes) != 1 or len(tasks) != 1 or len(args.seeds) != 1:
            raise SystemExit("--cell runs one recipe, task and seed")
        if not isinstance(recipe, BenchmarlRecipe):
            raise SystemExit("--cell runs a BenchMARL recipe (ddpg runs flockzoo train)")
        run_benchmarl(recipe, tasks[0], args.seeds[0], args.runs, settings)
        return 0
    jobs = [
        partial(cell, recipe, task, seed, args.runs, settings, args.cache)
        for recipe in recipes
        for seed in args.seeds  # seed-major: a run cut short leaves whole seeds
        for task in tasks
    ]
    start = time.perf_counter()
    if not args.assemble:
        run_cells(jobs, args.jobs)
    frames = {r.name: r.frames for r in recipes}
    cells = [json.loads(p.read_text()) for p in sorted(args.cache.glob("*/*/seed*.json"))]
    cells = [
        c
        for c in cells
        if frames.get(c["recipe"]) == c["train"]["frames"]
        and c["settings"] == settings
        and c["task"]["name"] in args.tasks
        and c["seed"] in args.seeds
    ]
    command = "python benchmarks/leaderboard.py " + shlex.join(
        ["--recipe", *args.recipe, "--tasks", *args.tasks, "--seeds", *map(str, args.seeds),
         "--episodes", str(args.episodes), "--eval-seeds", *map(str, args.eval_seeds)]
        + ([] if args.frames is None else ["--frames", str(args.frames)])
    )  # fmt: skip
    result = {"command": command, "settings": settings,
              "recipes": {r.name: r.budget for r in recipes},
              "wall_s": round(time.perf_counter() - start, 1), **board(cells)}  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(finite_json(result), indent=1, allow_nan=False) + "\n")
    print(markdown(result))
    print(f"wrote {args.out} ({len(cells)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
