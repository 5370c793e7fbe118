"""Policies x scenarios x population sizes x seeds -> one
[`SweepTable`][flockzoo.evaluation.SweepTable].

Why this shape: the paper's claim is about manual tuning across cases, so every comparison
needs the same cells for every policy, with an honest error bar. A cell (policy, scenario, n)
runs `episodes_per_seed` episodes in parallel worlds of the batched core for each seed;
each seed's value is the mean over its episodes (navigation time over its successful ones),
and the cell reports the mean over seeds with a 95% t-interval
(`flockzoo.evaluation.stats`). One core per (scenario, n) is built and reused across
policies and seeds: with the same seed every policy faces the same spawn layouts.

Policies come as factories `factory(config, seed) -> policy(obs, state)`, called once per
(cell, seed), so a stochastic policy's own generator restarts from the seed
([`flockzoo.baselines.policy_factory`][flockzoo.baselines.policy_factory]; a trained actor ignores
both arguments). A plain string is taken as a scripted controller's name.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import torch

from flockzoo.baselines import policy_factory
from flockzoo.config import POLICY_INTERFACE, FlockConfig
from flockzoo.evaluation.cells import (
    CellRows,
    Job,
    ScenarioSpec,
    cell_rows,
    scenario_label,
    split_options,
    sweep_jobs,
)
from flockzoo.evaluation.stats import mean_ci95
from flockzoo.evaluation.table import METRICS, SweepTable
from flockzoo.policy import Policy, PolicyFactory
from flockzoo.specs import SweepSpec

__all__ = [
    "CellRows",
    "Job",
    "PolicyFactory",
    "ScenarioSpec",
    "cell_rows",
    "checkpoint_factory",
    "local_cells",
    "resolve_factories",
    "scenario_label",
    "spec_factories",
    "split_options",
    "sweep",
    "sweep_factories",
    "sweep_jobs",
]


def resolve_factories(policies: Mapping[str, PolicyFactory | str]) -> dict[str, PolicyFactory]:
    """Turn scripted names into factories (parameters checked now, not mid-sweep)."""
    return {
        label: policy_factory(spec) if isinstance(spec, str) else spec
        for label, spec in policies.items()
    }


class CheckpointFactory:
    """The factory of a trained actor (a checkpoint source, `pretrained:NAME` included):
    loaded once, the same policy for every cell and seed.

    `env_options` are the checkpoint's values of the policy-interface fields
    (`flockzoo.config.POLICY_INTERFACE`: action frame, LiDAR layout, state channels): a sweep
    runs this policy in worlds with those values, whatever the sweep's own options say, since
    an actor trained on world-frame actions would otherwise steer in the body frame.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        # the training package on demand only
        from flockzoo.training.sources import load_source

        self.path = os.fspath(path)
        config, self.policy = load_source(path)  # one read of the checkpoint for both
        options = config.flock_options()
        defaults = FlockConfig()  # what the run trained with where it set nothing
        self.env_options = {k: options.get(k, getattr(defaults, k)) for k in POLICY_INTERFACE}

    def __call__(self, config: FlockConfig, seed: int) -> Policy:
        return self.policy


def checkpoint_factory(path: str | os.PathLike[str]) -> PolicyFactory:
    """A [`CheckpointFactory`][flockzoo.evaluation.sweep.CheckpointFactory] for `path`."""
    return CheckpointFactory(path)


def spec_factories(
    spec: SweepSpec, policies: Mapping[str, PolicyFactory | str] | None = None
) -> dict[str, PolicyFactory]:
    """Label -> factory for the spec's scripted policies (with their `policy_options`), its
    checkpoints, then `policies` (a library caller's own, e.g. a trained actor in memory)."""
    factories: dict[str, PolicyFactory] = {
        name: policy_factory(name, **spec.policy_options.get(name, {})) for name in spec.policies
    }
    for label, path in spec.checkpoints.items():
        factories[label] = checkpoint_factory(path)
    for label, factory in resolve_factories(policies or {}).items():
        if label in factories:
            raise ValueError(f"policy label {label!r} is given twice (spec and policies)")
        factories[label] = factory
    if not factories:
        raise ValueError("sweep needs at least one policy")
    return factories


@torch.no_grad()
def sweep(spec: SweepSpec, policies: Mapping[str, PolicyFactory | str] | None = None) -> SweepTable:
    """Evaluate every policy on every (scenario, n) of `spec` for every seed (module
    docstring).

    Args:
        spec: the policies, scenarios (registered names, GeoJSON/WKT files or
            [`Scenario`][flockzoo.geometry.Scenario] objects), population sizes, seeds, episodes
            per seed, episode length and env options; `spec.ray_address` runs the cells as
            Ray tasks, one per (scenario, n, seed), with the same table (needs the
            distributed extra).
        policies: more label -> factory (or scripted controller name), beside the spec's.

    Returns:
        A [`SweepTable`][flockzoo.evaluation.SweepTable] with rows ordered policy, then
            scenario, then n.
    """
    return sweep_factories(spec, spec_factories(spec, policies))


@torch.no_grad()
def sweep_factories(spec: SweepSpec, factories: Mapping[str, PolicyFactory]) -> SweepTable:
    """[`sweep`][flockzoo.evaluation.sweep.sweep] with the policies already resolved: exactly
    `factories`, whatever `spec.policies` and `spec.checkpoints` say."""
    split_options(spec.env_options, spec.max_cycles)  # an unknown option fails before any cell
    jobs = sweep_jobs(spec)
    results: Iterable[CellRows]
    if spec.ray_address is None:
        results = local_cells(spec, factories)
    else:
        # lazy, not a cycle (distributed imports only .cells): importing flockzoo.evaluation
        # (as training does) never loads the Ray side
        from flockzoo.evaluation.distributed import ray_cells

        results = ray_cells(spec, factories)
    rows: dict[tuple[str, str, int], dict[str, Any]] = {}
    seed_rows: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for (_, label, n), by_policy in zip(jobs, results, strict=True):
        for name, per_seed in by_policy.items():
            seed_rows[name, label, n] = per_seed
            rows[name, label, n] = _reduce(name, label, n, per_seed, spec.episodes)
    labels = [label for _, label, _ in jobs[:: len(spec.agents)]]
    order = list(itertools.product(factories, labels, [int(n) for n in spec.agents]))
    return SweepTable([rows[k] for k in order], [r for k in order for r in seed_rows[k]], METRICS)


def local_cells(spec: SweepSpec, factories: Mapping[str, PolicyFactory]) -> Iterator[CellRows]:
    """[`cell_rows`][flockzoo.evaluation.sweep.cell_rows] for each cell of the spec in this process,
    all seeds at once."""
    from tqdm.auto import tqdm

    jobs = sweep_jobs(spec)
    with tqdm(total=len(jobs), desc="sweep", unit="cell", disable=not spec.progress) as bar:
        for job in jobs:
            bar.set_postfix_str(f"{job[1]} n={job[2]}")
            yield cell_rows(spec, factories, job, spec.seeds)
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
