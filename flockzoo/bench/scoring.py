"""Scoring a policy on the benchmark's tasks: episodes -> per-episode scores -> statistics.

Per episode the score is the evaluation record's `score`: success x T_bound / max(T, T_bound),
the navigation community's SPL with time in place of path length (T the time to goal, T_bound
= D(spawn centre) / v_max from the map's navigation field), so 0 on failure and 1 only for a
flock that arrives at the physical bound. Contacts are reported beside it, never folded in.

Statistics come from rliable (the `bench-stats` extra), the field's reporting library: per task
the mean score with a 95 % percentile-bootstrap interval over the task's episodes (all maps
and evaluation seeds); across tasks the interquartile mean (IQM) with a stratified bootstrap
(episodes resampled within each task) and the score distribution (performance profile).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
import torch

from flockzoo.bench.tasks import TaskSpec, deal, get_task, task_names
from flockzoo.bench.tasks import training_maps as first_training_maps
from flockzoo.config import FlockConfig
from flockzoo.policy import Policy, PolicyFactory

STATS_INSTALL = 'pip install "flockzoo[bench-stats]"'
"""The command that adds rliable (and the arch and pandas versions it works with)."""

BOOTSTRAP_REPS = 2000
"""Bootstrap resamples of every interval (rliable's default is 50,000; 2,000 moves the
interval ends of these tables by less than 0.005)."""

BOOTSTRAP_SEED = 0
"""Seed of the bootstrap, so a table is the same every time it is made."""

EPISODE_KEYS = (
    "score",
    "success",
    "navigation_time",
    "time_bound",
    "contact_events_per_robot_minute",
    "contact_time_fraction",
    "arrived_fraction",
    "last_robot_time",
)
"""The per-episode record fields a task's result keeps (flockzoo.evaluation's names)."""


def rliable() -> tuple[ModuleType, ModuleType]:
    """(rliable.library, rliable.metrics), or an ImportError with the install command."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from rliable import library, metrics
    except ImportError as error:
        raise ImportError(
            f"flockzoo.bench's statistics need rliable (the 'bench-stats' extra), and importing "
            f"{error.name or 'rliable'!r} failed: {error}. Install it with: {STATS_INSTALL}",
            name=error.name,
        ) from error
    return library, metrics


@contextlib.contextmanager
def _seeded_bootstrap() -> Iterator[None]:
    """numpy's global generator seeded with BOOTSTRAP_SEED for the block, then put back.

    Why: arch (under rliable) deprecates `random_state` and draws from numpy's global
    generator (measured: an interval moved with `np.random.seed`), so without this the same
    episodes gave other intervals depending on what ran before in the process. Also silences
    arch's "random_state is deprecated" FutureWarning."""
    saved = np.random.get_state()  # noqa: NPY002 (the legacy global generator is what arch reads)
    np.random.seed(BOOTSTRAP_SEED)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            yield
    finally:
        np.random.set_state(saved)  # noqa: NPY002


def _interval(
    matrix: np.ndarray, aggregate: Callable[[np.ndarray], float]
) -> tuple[float, float, float]:
    """(point, low, high) of `aggregate` over a (runs, tasks) matrix, stratified bootstrap."""
    library, _ = rliable()
    with _seeded_bootstrap():
        point, interval = library.get_interval_estimates(
            {"x": matrix},
            lambda x: np.array([aggregate(x)]),
            reps=BOOTSTRAP_REPS,
            random_state=np.random.RandomState(BOOTSTRAP_SEED),
        )
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def _nanmean(values: Iterable[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


@dataclass
class TaskResult:
    """A policy's episodes on one task and their summary."""

    task: str
    episodes: list[dict[str, float]]
    """One record per episode (EPISODE_KEYS, plus `seed` and `map_seed`)."""

    def scores(self) -> np.ndarray:
        """(episodes,) the per-episode scores."""
        return np.array([e["score"] for e in self.episodes], dtype=float)

    def summary(self) -> dict[str, float]:
        """score (mean) with its 95 % interval, success rate, mean time to goal (successful
        episodes), mean time bound, contact events per robot-minute, episodes."""
        mean, low, high = _interval(self.scores()[:, None], lambda x: float(np.mean(x)))
        return {
            "score": mean,
            "score_low": low,
            "score_high": high,
            "success": _nanmean(e["success"] for e in self.episodes),
            "time_to_goal": _nanmean(e["navigation_time"] for e in self.episodes),
            "time_bound": _nanmean(e["time_bound"] for e in self.episodes),
            "contacts_per_robot_min": _nanmean(
                e["contact_events_per_robot_minute"] for e in self.episodes
            ),
            "episodes": float(len(self.episodes)),
        }


def score_matrix(results: Sequence[TaskResult]) -> np.ndarray:
    """(runs, tasks) matrix of episode scores, runs = the fewest episodes of any task (a
    task with more keeps its first ones, in seed and map order)."""
    runs = min(len(r.episodes) for r in results)
    return np.stack([r.scores()[:runs] for r in results], axis=1)


def aggregate(results: Sequence[TaskResult]) -> dict[str, float]:
    """IQM of the episode scores across tasks with its stratified-bootstrap 95 % interval,
    and the mean of the tasks' success rates, times and contacts."""
    _, metrics = rliable()
    iqm, low, high = _interval(score_matrix(results), metrics.aggregate_iqm)
    summaries = [r.summary() for r in results]
    out = {"score": iqm, "score_low": low, "score_high": high}
    for key in ("success", "time_to_goal", "time_bound", "contacts_per_robot_min"):
        out[key] = _nanmean(s[key] for s in summaries)
    out["episodes"] = float(sum(s["episodes"] for s in summaries))
    return out


def paired_difference(
    scores: Mapping[str, Sequence[float]], reference: Mapping[str, Sequence[float]]
) -> tuple[float, float, float]:
    """Mean per-episode score difference (policy minus reference) over every task's episodes,
    and its 95 % bootstrap interval with the episodes resampled within each task
    (BOOTSTRAP_REPS resamples, seed BOOTSTRAP_SEED, so the same episodes give the same
    interval).

    `scores` and `reference` map the same tasks to episode scores in the same order: a policy
    and a reference scored on the same maps and spawns, so that the pairing takes out what
    the episodes themselves vary by.
    """
    if set(scores) != set(reference):
        raise ValueError(f"tasks differ: {sorted(scores)} against {sorted(reference)}")
    diffs = [np.asarray(scores[t], dtype=float) - np.asarray(reference[t], dtype=float)
             for t in scores]  # fmt: skip
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = np.empty(BOOTSTRAP_REPS)
    for k in range(BOOTSTRAP_REPS):
        means[k] = np.concatenate([d[rng.integers(0, d.size, d.size)] for d in diffs]).mean()
    point = float(np.concatenate(diffs).mean())
    return point, float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def performance_profile(
    score_dict: dict[str, np.ndarray], taus: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """rliable's score distributions: for each label, the fraction of episodes (over all
    tasks) scoring above each tau, with 95 % intervals."""
    library, _ = rliable()
    with _seeded_bootstrap():
        return library.create_performance_profile(score_dict, taus, reps=BOOTSTRAP_REPS)


def scored_rounds(
    task: TaskSpec,
    episodes: int,
    seeds: Sequence[int],
    interface: dict[str, Any] | None = None,
    training_maps: int = 0,
) -> Iterator[tuple[Any, int, int | None, int, int]]:
    """Where a task's scored episodes run, in the order [`run_task`][flockzoo.bench.run_task]
    runs them: one core, as wide as the most episodes dealt to one map, put on each map in turn;
    yields (core, evaluation seed, map seed, episodes on the map, spawn seed), the core already
    on that map (`evaluate_on(core, policy, episodes, spawn seed)` resets it). Anything that
    must see the same spawns as the scores (the arrival bound of
    `benchmarks/arrival_headroom.py`) walks these rounds instead of dealing them again.

    With `training_maps` > 0 the rounds are the task's first `training_maps` training maps
    (those meeting its route filter) with training spawns (seeds `1000 seed + map index`).
    """
    from flockzoo.batched import BatchedFlock

    maps = task.maps
    spawn: Callable[[int, int], int] = task.spawn_seed
    if training_maps:
        maps = tuple(first_training_maps(task, training_maps))

        def training_spawn(seed: int, index: int) -> int:
            return 1000 * seed + index

        spawn = training_spawn

    plans = [deal(maps, episodes, k) for k in range(len(seeds))]
    width = max(count for plan in plans for _, _, count in plan)
    core = BatchedFlock(
        num_envs=width, scenario_seed=plans[0][0][1] or 0, **task.env_kwargs(**(interface or {}))
    )
    for seed, plan in zip(seeds, plans, strict=True):
        for index, map_seed, count in plan:
            if map_seed is not None:
                core.set_scenario(task.scenario, map_seed)
            yield core, seed, map_seed, count, spawn(seed, index)


def run_task(
    task: TaskSpec | str,
    factory: PolicyFactory,
    episodes: int = 8,
    seeds: Sequence[int] = (0,),
    interface: dict[str, Any] | None = None,
    progress: Callable[[int], object] | None = None,
    training_maps: int = 0,
) -> TaskResult:
    """`episodes` episodes per evaluation seed on the task's held-out maps (dealt round-robin
    over them), the policy built by `factory(config, seed)` once per seed.

    With `training_maps` > 0 the episodes run instead on the task's first `training_maps`
    training maps (those meeting its route filter) and training spawns (seeds `1000 seed +
    map index`, below EVAL_SPAWN_START): what a search of a controller's settings may see.

    Args:
        task: a TaskSpec or a task name.
        factory: `factory(config, seed) -> policy` (config: the task's FlockConfig with the
            interface options).
        episodes: episodes per seed.
        seeds: evaluation seeds (spawn layouts and the policy's own seed), 0 to 999.
        interface: the policy's observation / action options (POLICY_INTERFACE fields, e.g.
            `path_lookahead`), added to the task's env.
        progress: called with the number of episodes finished after each map.
    """
    from flockzoo.evaluation import evaluate_on

    task = get_task(task)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one, got {list(seeds)}")
    config = task.config(**(interface or {}))
    records: list[dict[str, float]] = []
    policy: Policy | None = None
    policy_seed: int | None = None
    for core, seed, map_seed, count, spawn in scored_rounds(
        task, episodes, seeds, interface, training_maps
    ):
        if policy is None or seed != policy_seed:
            policy, policy_seed = factory(config, seed), seed
        result = evaluate_on(core, policy, count, spawn)
        for record in result.records:
            row = {k: float(record[k]) for k in EPISODE_KEYS}
            row["seed"] = float(seed)
            row["map_seed"] = math.nan if map_seed is None else float(map_seed)
            records.append(row)
        if progress is not None:
            progress(count)
    return TaskResult(task.name, records)


def as_factory(policy: Policy | None = None, factory: PolicyFactory | None = None) -> PolicyFactory:
    """A PolicyFactory from a plain policy (the same object for every seed) or a factory."""
    if (policy is None) == (factory is None):
        raise ValueError("give a policy or a factory, not both or neither")
    if factory is not None:
        return factory
    fixed = policy

    def build(config: FlockConfig, seed: int) -> Policy:
        assert fixed is not None
        return fixed

    return build


@dataclass
class Scores:
    """What [`score`][flockzoo.bench.score] returns: per-task results and the aggregate."""

    results: list[TaskResult]

    def table(self) -> list[dict[str, Any]]:
        """One row per task (task, score, score_low, score_high, success, time_to_goal,
        time_bound, contacts_per_robot_min, episodes), then the aggregate row ("IQM")."""
        rows: list[dict[str, Any]] = [{"task": r.task, **r.summary()} for r in self.results]
        rows.append({"task": "IQM", **aggregate(self.results)})
        return rows


@torch.no_grad()
def score(
    policy: Policy | None = None,
    tasks: Sequence[str | TaskSpec] | None = None,
    episodes: int = 8,
    seeds: Sequence[int] = (0, 1),
    *,
    factory: PolicyFactory | None = None,
    interface: dict[str, Any] | None = None,
) -> Scores:
    """Score any callable `policy(obs, state) -> action` (or a `factory(config, seed) ->
    policy`) on the benchmark's tasks (default: all).

    Example:
        ```python
        from flockzoo import bench
        from flockzoo.baselines import make_policy

        scores = bench.score(factory=lambda config, seed: make_policy("field", config, seed),
                             tasks=["open"], episodes=4, seeds=[0])
        print(scores.table()[0]["score"])
        ```
    """
    rliable()  # the statistics' dependency, checked before any episode runs
    make = as_factory(policy, factory)
    chosen = [get_task(t) for t in (tasks or task_names())]
    return Scores([run_task(t, make, episodes, seeds, interface) for t in chosen])
