"""The flockzoo benchmark: a ladder of tasks scored against the physical bound.

* Tasks ([`flockzoo.bench.tasks`][flockzoo.bench.tasks]): named, frozen
  [`TaskSpec`][flockzoo.bench.TaskSpec]s (env version and options, map family, n, episode
  length, training map seeds and the disjoint held-out maps and spawns); `TASKS`, `get_task`.
* Score ([`flockzoo.bench.scoring`][flockzoo.bench.scoring]): per episode, success x T_bound /
  max(T, T_bound); per task the mean with a 95 % bootstrap interval; across tasks the IQM with
  a stratified-bootstrap interval and performance profiles (rliable, the `bench-stats` extra).
  [`score`][flockzoo.bench.score] scores any callable `policy(obs, state) -> action`.
* References ([`flockzoo.bench.references`][flockzoo.bench.references]): the scripted
  controllers' scores shipped as data (references.json, made by
  `benchmarks/bench_references.py`), and each task's headroom.
* [`run_bench`][flockzoo.bench.run_bench] ([`flockzoo.bench.report`][flockzoo.bench.report]):
  what `flockzoo bench` runs; resumable folders of scores.csv, scores.json and a plot.

docs/benchmark.md is the manual.
"""

from __future__ import annotations

from flockzoo.bench.references import headroom, load_references, needs_learning, reference_rows
from flockzoo.bench.report import BenchReport, list_tasks, run_bench
from flockzoo.bench.scoring import (
    Scores,
    TaskResult,
    aggregate,
    paired_difference,
    run_task,
    score,
)
from flockzoo.bench.tasks import (
    EVAL_SPAWN_START,
    NO_LEARNING_HEADROOM,
    SUITE_VERSION,
    TASKS,
    TaskSpec,
    get_task,
    task_names,
)

__all__ = [
    "EVAL_SPAWN_START",
    "NO_LEARNING_HEADROOM",
    "SUITE_VERSION",
    "TASKS",
    "BenchReport",
    "Scores",
    "TaskResult",
    "TaskSpec",
    "aggregate",
    "get_task",
    "headroom",
    "list_tasks",
    "load_references",
    "needs_learning",
    "paired_difference",
    "reference_rows",
    "run_bench",
    "run_task",
    "score",
    "task_names",
]
