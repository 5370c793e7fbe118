"""A sweep's cells as Ray tasks: ``flockzoo sweep --ray-address ADDRESS``.

The unit of work is :func:`flockzoo.evaluation.sweep.cell_rows` on one (scenario, n) and one
seed, so a sweep of S scenarios x N sizes x K seeds is S N K independent tasks of one CPU
each, spread over the cluster as cores free up. Each task builds its own core; a seed's
row depends only on (scenario, n, config, seed), so the table equals the one-process sweep
row for row (``tests/test_sweep_ray.py``). The policies (scripted factories or a trained
actor) are put in Ray's object store once and shared by every task, and scenario files are
read in the driver, so remote nodes need neither checkpoints nor GeoJSON files, only
flockzoo installed, as for training (docs/distributed.md).

Ray is imported only inside :func:`ray_cells`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from flockzoo._ray import ray_session
from flockzoo.config import FlockConfig
from flockzoo.evaluation.sweep import CellRows, ScenarioSpec, cell_rows
from flockzoo.geometry import Scenario
from flockzoo.scenarios import make, names


def _portable(scenario: ScenarioSpec, n: int, config: FlockConfig) -> ScenarioSpec:
    """A scenario file is read here, in the driver, so remote nodes need not have it."""
    if isinstance(scenario, Scenario) or (isinstance(scenario, str) and scenario in names()):
        return scenario
    return make(scenario, n_agents=n, robot_radius=config.robot_radius)


def ray_cells(
    address: str,
    jobs: Sequence[tuple[ScenarioSpec, str, int]],
    seeds: Sequence[int],
    shared: Mapping[str, Any],
    progress: bool = True,
) -> list[CellRows]:
    """:func:`cell_rows` for every (scenario, label, n) of ``jobs``, one Ray task per seed.

    Args:
        address: Ray address ("auto", "HOST:PORT", "local"; see :func:`flockzoo._ray.ray_session`).
        jobs: the sweep's cells, (scenario, label, n) each.
        seeds: the seeds of every cell.
        shared: the remaining keyword arguments of :func:`cell_rows` (policies, episodes per
            seed, config, core options, worlds), the same for every task.
        progress: a tqdm bar over finished tasks.

    Returns:
        One :data:`CellRows` per job, in the order of ``jobs``, seeds in the order given.
    """
    from tqdm.auto import tqdm

    with ray_session(address) as ray:
        task = ray.remote(num_cpus=1)(cell_rows)
        refs = {name: ray.put(value) for name, value in shared.items()}
        specs = [_portable(scenario, n, shared["config"]) for scenario, _, n in jobs]
        pending = {
            task.remote(specs[j], label, n, [seed], **refs): (j, s)
            for j, (_, label, n) in enumerate(jobs)
            for s, seed in enumerate(seeds)
        }
        done: dict[tuple[int, int], CellRows] = {}
        with tqdm(total=len(pending), desc="sweep", unit="task", disable=not progress) as bar:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    done[pending.pop(ref)] = ray.get(ref)
                    bar.update(1)
    return [
        {name: [done[j, s][name][0] for s in range(len(seeds))] for name in shared["factories"]}
        for j in range(len(jobs))
    ]
