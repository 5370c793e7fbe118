"""A sweep's cells and its unit of work, shared by the local sweep and its Ray tasks.

:func:`cell_rows` evaluates every policy on one (scenario, n) for some seeds;
:mod:`flockzoo.evaluation.sweep` runs it per cell in this process and
:mod:`flockzoo.evaluation.distributed` runs it per (cell, seed) as Ray tasks. A leaf of the
evaluation package (it imports neither of those two), so both import it at module level.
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

    One core is built and reused across policies and seeds; a seed's row depends only on
    (scenario, n, config, seed), not on what the core ran before
    (:func:`~flockzoo.evaluation.episodes.evaluate_on`). That is what lets a sweep run a cell
    for all seeds here or split it into one task per seed on Ray
    (:mod:`flockzoo.evaluation.distributed`) and get the same table.
    """
    scenario, label, n = job
    config, core_options = split_options(spec.env_options, spec.max_cycles)
    worlds = min(spec.episodes, spec.num_envs or spec.episodes)
    core = BatchedFlock(
        num_envs=worlds, n_agents=int(n), scenario=scenario, config=config, **core_options
    )
    out: CellRows = {}
    for name, factory in factories.items():
        out[name] = []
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
