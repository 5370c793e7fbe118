"""Policies x scenarios x population sizes x seeds -> one :class:`SweepTable`.

Why this shape: the paper's claim is about manual tuning across cases, so every comparison
needs the same cells for every policy, with an honest error bar. A cell (policy, scenario, n)
runs ``episodes_per_seed`` episodes in parallel worlds of the batched core for each seed;
each seed's value is the mean over its episodes (navigation time over its successful ones),
and the cell reports the mean over seeds with a 95% t-interval
(:mod:`flockzoo.evaluation.stats`). One core per (scenario, n) is built and reused across
policies and seeds: with the same seed every policy faces the same spawn layouts.

Policies come as factories ``factory(config, seed) -> policy(obs, state)``, called once per
(cell, seed), so a stochastic policy's own generator restarts from the seed
(:func:`flockzoo.baselines.policy_factory`; a trained actor ignores both arguments). A plain
string is taken as a scripted controller's name.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.evaluation.episodes import Policy, evaluate_on
from flockzoo.evaluation.stats import mean_ci95
from flockzoo.evaluation.table import METRICS, SweepTable
from flockzoo.geometry import Scenario

PolicyFactory = Callable[[FlockConfig, int], Policy]
"""``factory(config, seed) -> policy(obs (B, n, D), state (B, k, k, C)) -> action (B, n, 2)``."""

ScenarioSpec = str | os.PathLike[str] | Scenario

_CORE_OPTIONS = ("scenario_seed", "backend", "device", "dtype")
"""Options that go to :class:`BatchedFlock` itself; the rest are :class:`FlockConfig` fields."""


def scenario_label(scenario: ScenarioSpec) -> str:
    """The name a scenario gets in tables and file names: registered name, file stem, or
    ``Scenario.name``."""
    if isinstance(scenario, Scenario):
        return scenario.name
    text = os.fspath(scenario)
    return Path(text).stem if Path(text).suffix else text


def split_options(
    options: Mapping[str, Any], max_cycles: int | None = None
) -> tuple[FlockConfig, dict[str, Any]]:
    """(config, core keyword arguments) from env options; an unknown name is a ``TypeError``."""
    fields = {k: v for k, v in options.items() if k not in _CORE_OPTIONS}
    if max_cycles is not None:
        fields["max_cycles"] = max_cycles
    core = {k: v for k, v in options.items() if k in _CORE_OPTIONS}
    return FlockConfig.from_options(fields), core


def resolve_factories(policies: Mapping[str, PolicyFactory | str]) -> dict[str, PolicyFactory]:
    """Turn scripted names into factories (parameters checked now, not mid-sweep)."""
    from flockzoo.baselines import policy_factory

    if not policies:
        raise ValueError("sweep needs at least one policy")
    return {
        label: policy_factory(spec) if isinstance(spec, str) else spec
        for label, spec in policies.items()
    }


@torch.no_grad()
def sweep(
    policies: Mapping[str, PolicyFactory | str],
    scenarios: Sequence[ScenarioSpec] = ("open",),
    population_sizes: Sequence[int] = (9,),
    seeds: Sequence[int] = (0, 1, 2),
    episodes_per_seed: int = 4,
    max_cycles: int = 1000,
    *,
    num_envs: int | None = None,
    progress: bool = True,
    ray_address: str | None = None,
    **options: Any,
) -> SweepTable:
    """Evaluate every policy on every (scenario, n) for every seed (module docstring).

    Args:
        policies: label -> factory (or scripted controller name).
        scenarios: registered names, GeoJSON/WKT files or :class:`Scenario` objects.
        population_sizes: robot counts n.
        seeds: one batch of episodes per seed; >= 2 seeds give a confidence interval.
        episodes_per_seed: episodes per seed (parallel worlds unless ``num_envs`` is smaller).
        max_cycles: episode length limit [steps].
        num_envs: parallel worlds per core (default ``episodes_per_seed``).
        progress: show a tqdm bar over cells.
        ray_address: run the cells as Ray tasks, one per (scenario, n, seed), on the cluster
            at this address ("auto", "HOST:PORT", "local"); the table is the same as
            without it. Needs the distributed extra.
        **options: :class:`FlockConfig` fields and ``scenario_seed`` / ``backend`` /
            ``device`` / ``dtype``, the same for every cell.

    Returns:
        A :class:`SweepTable` with rows ordered policy, then scenario, then n.
    """
    if episodes_per_seed < 1:
        raise ValueError(f"episodes_per_seed must be >= 1, got {episodes_per_seed}")
    if not scenarios or not population_sizes or not seeds:
        raise ValueError("sweep needs at least one scenario, population size and seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {list(seeds)}")
    factories = resolve_factories(policies)
    config, core_options = split_options(options, max_cycles)
    labels = [scenario_label(s) for s in scenarios]
    if len(set(labels)) != len(labels):
        raise ValueError(f"scenario labels must be distinct, got {labels}")
    worlds = min(episodes_per_seed, num_envs or episodes_per_seed)

    jobs = [
        (scenario, label, int(n))
        for (scenario, label), n in itertools.product(
            zip(scenarios, labels, strict=True), population_sizes
        )
    ]
    shared = {
        "factories": factories,
        "episodes_per_seed": episodes_per_seed,
        "config": config,
        "core_options": core_options,
        "worlds": worlds,
    }
    if ray_address is None:
        results = _local_cells(jobs, seeds, shared, progress)
    else:
        from flockzoo.evaluation.distributed import ray_cells

        results = ray_cells(ray_address, jobs, seeds, shared, progress)
    rows: dict[tuple[str, str, int], dict[str, Any]] = {}
    seed_rows: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for (_, label, n), by_policy in zip(jobs, results, strict=True):
        for name, per_seed in by_policy.items():
            seed_rows[name, label, n] = per_seed
            rows[name, label, n] = _reduce(name, label, n, per_seed, episodes_per_seed)
    order = list(itertools.product(factories, labels, [int(n) for n in population_sizes]))
    return SweepTable([rows[k] for k in order], [r for k in order for r in seed_rows[k]], METRICS)


CellRows = dict[str, list[dict[str, Any]]]
"""Policy label -> one row per seed (in the order of the seeds given)."""


@torch.no_grad()
def cell_rows(
    scenario: ScenarioSpec,
    label: str,
    n: int,
    seeds: Sequence[int],
    factories: Mapping[str, PolicyFactory],
    episodes_per_seed: int,
    config: FlockConfig,
    core_options: Mapping[str, Any],
    worlds: int,
) -> CellRows:
    """The sweep's unit of work: every policy on one (scenario, n) for the given seeds.

    One core is built and reused across policies and seeds; a seed's row depends only on
    (scenario, n, config, seed), not on what the core ran before
    (:func:`~flockzoo.evaluation.episodes.evaluate_on`). That is what lets a sweep run a cell
    for all seeds here or split it into one task per seed on Ray
    (:mod:`flockzoo.evaluation.distributed`) and get the same table.
    """
    core = BatchedFlock(
        num_envs=worlds, n_agents=int(n), scenario=scenario, config=config, **core_options
    )
    out: CellRows = {}
    for name, factory in factories.items():
        out[name] = []
        for seed in seeds:
            summary = evaluate_on(
                core, factory(core.config, int(seed)), episodes_per_seed, int(seed)
            ).summary()
            out[name].append(
                {
                    "policy": name,
                    "scenario": label,
                    "n_agents": int(n),
                    "seed": int(seed),
                    "episodes": episodes_per_seed,
                    **{m: summary[m] for m in METRICS},
                }
            )
    return out


def _local_cells(
    jobs: Sequence[tuple[ScenarioSpec, str, int]],
    seeds: Sequence[int],
    shared: Mapping[str, Any],
    progress: bool,
) -> Iterator[CellRows]:
    """:func:`cell_rows` for each (scenario, label, n) in this process, all seeds at once."""
    from tqdm.auto import tqdm

    with tqdm(total=len(jobs), desc="sweep", unit="cell", disable=not progress) as bar:
        for scenario, label, n in jobs:
            bar.set_postfix_str(f"{label} n={n}")
            yield cell_rows(scenario, label, n, seeds, **shared)
            bar.update(1)


def _reduce(
    policy: str, scenario: str, n: int, per_seed: list[dict[str, Any]], episodes: int
) -> dict[str, Any]:
    """One table row from the cell's per-seed rows (mean and 95% half-width per metric)."""
    row: dict[str, Any] = {
        "policy": policy,
        "scenario": scenario,
        "n_agents": n,
        "seeds": len(per_seed),
        "episodes": episodes * len(per_seed),
    }
    for m in METRICS:
        mean, half, _ = mean_ci95(r[m] for r in per_seed)
        row[m], row[f"{m}_ci95"] = mean, half
    return row
