"""A sweep's cells as Ray tasks: `flockzoo sweep --ray-address ADDRESS`.

The unit of work is [`flockzoo.evaluation.cells.cell_rows`][flockzoo.evaluation.sweep.cell_rows] on
one (scenario, n) and one seed, given the [`SweepSpec`][flockzoo.specs.SweepSpec] itself, so a sweep
of S scenarios x N sizes x K seeds is S N K independent tasks of one CPU each, spread over the
cluster as cores free up. Each task builds its own core; a seed's row depends only on (scenario, n,
config, seed), so the table equals the one-process sweep row for row (`tests/test_sweep_ray.py`).
The policies (scripted factories or a trained actor) are put in Ray's object store once and shared
by every task, and scenario files are read in the driver, so remote nodes need neither checkpoints
nor GeoJSON files, only flockzoo installed, as for training (docs/distributed.md).

Ray is imported only inside [`ray_cells`][flockzoo.evaluation.distributed.ray_cells].
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from flockzoo._ray import ray_session
from flockzoo.config import FlockConfig
from flockzoo.evaluation.cells import (
    CellRows,
    ScenarioSpec,
    cell_rows,
    split_options,
    sweep_jobs,
)
from flockzoo.geometry import Scenario
from flockzoo.policy import PolicyFactory
from flockzoo.scenarios import make, names
from flockzoo.specs import SweepSpec


def _portable(scenario: ScenarioSpec, n: int, config: FlockConfig) -> ScenarioSpec:
    """A scenario file is read here, in the driver, so remote nodes need not have it."""
    if isinstance(scenario, Scenario) or (isinstance(scenario, str) and scenario in names()):
        return scenario
    return make(scenario, n_agents=n, robot_radius=config.robot_radius)


def ray_cells(spec: SweepSpec, factories: Mapping[str, PolicyFactory]) -> list[CellRows]:
    """[`cell_rows`][flockzoo.evaluation.sweep.cell_rows] for every cell of `spec`, one Ray task per
    (cell, seed), on the cluster at `spec.ray_address` ("auto", "HOST:PORT", "local"; see
    `flockzoo._ray.ray_session`); `spec.progress` shows a tqdm bar over finished tasks.

    Returns:
        One `CellRows` per cell, in the order of `sweep_jobs`, seeds in the order given.
    """
    from tqdm.auto import tqdm

    if spec.ray_address is None:
        raise ValueError("ray_cells needs SweepSpec.ray_address (e.g. 'auto')")
    jobs = sweep_jobs(spec)
    config, _ = split_options(spec.env_options, spec.max_cycles)
    seeds = list(spec.seeds)
    with ray_session(spec.ray_address) as ray:
        task = ray.remote(num_cpus=1)(cell_rows)
        spec_ref, factories_ref = ray.put(spec), ray.put(dict(factories))
        pending: dict[Any, tuple[int, int]] = {
            task.remote(spec_ref, factories_ref, (_portable(scenario, n, config), label, n),
                        [seed]): (j, s)
            for j, (scenario, label, n) in enumerate(jobs)
            for s, seed in enumerate(seeds)
        }  # fmt: skip
        done: dict[tuple[int, int], CellRows] = {}
        with tqdm(total=len(pending), desc="sweep", unit="task", disable=not spec.progress) as bar:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    done[pending.pop(ref)] = ray.get(ref)
                    bar.update(1)
    return [
        {name: [done[j, s][name][0] for s in range(len(seeds))] for name in factories}
        for j in range(len(jobs))
    ]
