"""A sweep's cells and its unit of work, shared by the local sweep and its Ray tasks.

[`cell_rows`][flockzoo.evaluation.sweep.cell_rows] evaluates every policy on one (scenario, n) for
some seeds; [`flockzoo.evaluation.sweep`][flockzoo.evaluation.sweep] runs it per cell in this
process and [`flockzoo.evaluation.distributed`][flockzoo.evaluation.distributed] runs it per (cell,
seed) as Ray tasks. A leaf of the evaluation package (it imports neither of those two), so both
import it at module level.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.evaluation.episodes import evaluate_on
from flockzoo.evaluation.table import METRICS
from flockzoo.geometry import Scenario
from flockzoo.policy import PolicyFactory
from flockzoo.specs import SweepSpec

ScenarioSpec = str | os.PathLike[str] | Scenario

_CORE_OPTIONS = ("scenario_seed", "backend", "device", "dtype")
"""Options that go to [`BatchedFlock`][flockzoo.batched.BatchedFlock] itself; the rest are
[`FlockConfig`][flockzoo.config.FlockConfig] fields."""


def scenario_label(scenario: ScenarioSpec) -> str:
    """The name a scenario gets in tables and file names: registered name, file stem, or
    `Scenario.name`."""
    if isinstance(scenario, Scenario):
        return scenario.name
    text = os.fspath(scenario)
    return Path(text).stem if Path(text).suffix else text


def split_options(
    options: Mapping[str, Any], max_cycles: int | None = None
) -> tuple[FlockConfig, dict[str, Any]]:
    """(config, core keyword arguments) from env options; an unknown name is a `TypeError`."""
    fields = {k: v for k, v in options.items() if k not in _CORE_OPTIONS}
    if max_cycles is not None:
        fields["max_cycles"] = max_cycles
    core = {k: v for k, v in options.items() if k in _CORE_OPTIONS}
    return FlockConfig.from_options(fields), core


Job = tuple[ScenarioSpec, str, int]
"""One (scenario, label, n) cell of a sweep, all policies and seeds."""


def sweep_jobs(spec: SweepSpec) -> list[Job]:
    """The spec's cells in table order: scenario, then n."""
    labels = [scenario_label(s) for s in spec.scenarios]
    if len(set(labels)) != len(labels):
        raise ValueError(f"scenario labels must be distinct, got {labels}")
    return [
        (scenario, label, int(n))
        for (scenario, label), n in itertools.product(
            zip(spec.scenarios, labels, strict=True), spec.agents
        )
    ]


def policy_options(options: Mapping[str, Any], factory: PolicyFactory) -> dict[str, Any]:
    """The env options `factory`'s policy runs with: `options` (the sweep's), with the
    factory's own `env_options` on top (a checkpoint's policy-interface fields, see
    [`CheckpointFactory`][flockzoo.evaluation.sweep.CheckpointFactory]); scripted policies
    have none."""
    return {**options, **getattr(factory, "env_options", {})}


def cell_core(
    spec: SweepSpec,
    job: Job,
    worlds: int,
    factory: PolicyFactory,
    cores: dict[str, BatchedFlock],
) -> BatchedFlock:
    """The core of `job` (a cell) that `factory`'s policy runs in, built once per distinct
    set of options and kept in `cores`: policies with the sweep's options share one core."""
    scenario, _, n = job
    options = policy_options(spec.env_options, factory)
    key = repr(sorted(options.items()))
    if key not in cores:
        config, core_options = split_options(options, spec.max_cycles)
        cores[key] = BatchedFlock(
            num_envs=worlds, n_agents=int(n), scenario=scenario, config=config, **core_options
        )
    return cores[key]


CellRows = dict[str, list[dict[str, Any]]]
"""Policy label -> one row per seed (in the order of the seeds given)."""


@torch.no_grad()
def cell_rows(
    spec: SweepSpec,
    factories: Mapping[str, PolicyFactory],
    job: Job,
    seeds: Sequence[int],
) -> CellRows:
    """The sweep's unit of work: every policy on one (scenario, n) for the given seeds.

    One core is built and reused across policies and seeds (one per distinct set of
    policy-interface options: `cell_core`); a seed's
    row depends only on
    (scenario, n, config, seed), not on what the core ran before
    ([`evaluate_on`][flockzoo.evaluation.evaluate_on]). That is what lets a sweep run a cell
    for all seeds here or split it into one task per seed on Ray
    ([`flockzoo.evaluation.distributed`][flockzoo.evaluation.distributed]) and get the same table.
    """
    _, label, n = job
    worlds = min(spec.episodes, spec.num_envs or spec.episodes)
    cores: dict[str, BatchedFlock] = {}
    out: CellRows = {}
    for name, factory in factories.items():
        out[name] = []
        core = cell_core(spec, job, worlds, factory, cores)
        for seed in seeds:
            summary = evaluate_on(
                core, factory(core.config, int(seed)), spec.episodes, int(seed)
            ).summary()
            out[name].append(
                {
                    "policy": name,
                    "scenario": label,
                    "n_agents": int(n),
                    "seed": int(seed),
                    "episodes": spec.episodes,
                    **{m: summary[m] for m in METRICS},
                }
            )
    return out
