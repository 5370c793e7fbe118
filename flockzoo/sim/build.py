"""Building a world from a scenario: the map every world of a batched core steps on.

[`BatchedFlock`][flockzoo.batched.BatchedFlock] steps B worlds; what they step on is built
here, in one direction: a scenario source (a registered name, a file or a
[`Scenario`][flockzoo.geometry.Scenario]), its map seed, the population and the
[`FlockConfig`][flockzoo.config.FlockConfig] go in, and a [`BuiltMap`][flockzoo.sim.build.BuiltMap]
comes out:

* the scenario built and validated for the population (flock_v1 grows a goal region too small
  to hold the flock, `flockzoo.scenarios.goal`);
* its walls and obstacles as segments (S, 4), its path as a
  [`PathGeometry`][flockzoo.sim.path.PathGeometry] on the core's device and dtype, and, for
  flock_v1, its navigation field as arrays and tensors;
* what the compiled task kernels read of it: the task parameters as plain tuples
  (`_task_kernels.TaskParams`, `_field_task_kernels.FieldTaskParams`) and numpy views of the
  path's tensors.

A `BuiltMap` is immutable and refers to no core: switching maps (`set_scenario`, a map seed
drawn at reset) builds a new one and the core adopts it. Nothing here draws a random number,
so building a map changes no trajectory. This module never imports `flockzoo.batched`.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np
import torch

from flockzoo import scenarios, task
from flockzoo.config import FlockConfig, check_seed
from flockzoo.geometry import Scenario
from flockzoo.geometry.field import NavigationField, build_field
from flockzoo.scenarios.goal import fit_goal
from flockzoo.sim import _field_task_kernels, _task_kernels
from flockzoo.sim.path import PathGeometry

ScenarioSource = str | os.PathLike[str] | Scenario
"""What a map is built from: a registered name, a GeoJSON/WKT file path or a `Scenario`."""

__all__ = ["BuiltMap", "ScenarioSource", "build_map", "describe"]


@dataclasses.dataclass(frozen=True, eq=False)
class BuiltMap:
    """One map, built for a population and a config (module docstring); read-only.

    Attributes:
        scenario: the built [`Scenario`][flockzoo.geometry.Scenario] (goal fitted in flock_v1).
        source: what it was built from (name, path or object; a seeded one is rebuilt from it
            with another seed).
        seed: its map seed (None for a scenario that is not seeded).
        segments: (S, 4) float64 walls and obstacles, rows [x0, y0, x1, y1] [m].
        path: the path on the core's device and dtype.
        goal_radius: [m] radius of the goal region.
        bounds: (x0, y0, x1, y1) [m] of the arena (the state grid's extent).
        field: the navigation field (flock_v1; None in flock_v0).
        field_arrays: the field for the compiled kernels, `NavigationField.arrays()`
            (distance, dir_x, dir_y, params); () without a field.
        field_tensors: (distance, dir_x, dir_y) as tensors on the core's device; () without.
        task_values: `tuple(TaskParams)`, what flock_v0's compiled task step takes.
        field_values: `tuple(FieldTaskParams)`, what flock_v1's takes; () in flock_v0.
    """

    scenario: Scenario
    source: ScenarioSource
    seed: int | None
    segments: np.ndarray
    path: PathGeometry
    goal_radius: float
    bounds: tuple[float, float, float, float]
    field: NavigationField | None
    field_arrays: tuple[np.ndarray, ...]
    field_tensors: tuple[torch.Tensor, ...]
    task_values: tuple[Any, ...]
    field_values: tuple[Any, ...]

    def path_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """numpy views of the path's segments, tangent, seg_length and start_length, as the
        compiled task kernels take them (CPU tensors only)."""
        path = self.path
        return (
            path.segments.numpy(),
            path.tangent.numpy(),
            path.seg_length.numpy(),
            path.start_length.numpy(),
        )


def build_map(
    source: ScenarioSource,
    seed: int,
    n_agents: int,
    config: FlockConfig,
    device: torch.device,
    dtype: torch.dtype,
) -> BuiltMap:
    """The map of `source` (with map seed `seed`) for `n_agents` robots under `config`, its
    tensors on `device` in `dtype`.

    Raises:
        TypeError, ValueError: `seed` is not an int >= 0; the scenario is unknown or invalid
            for this population (an error about a file names the file);
            `FlockConfig.map_seeds` draws maps but the scenario is not seeded.
    """
    checked = check_seed(seed, "scenario_seed")
    if checked is None:
        raise TypeError("scenario_seed must be an int >= 0, got None")
    seeded = scenarios.is_seeded(source)
    if config.map_seeds != "fixed" and not seeded:
        raise ValueError(
            f"FlockConfig.map_seeds={config.map_seeds!r} draws a map per episode, but "
            f"scenario {describe(source)} is not seeded; seeded scenarios: "
            f"{[name for name in scenarios.names() if scenarios.is_seeded(name)]}"
        )
    try:
        built, field = _scenario_and_field(source, checked, n_agents, config, dtype)
    except ValueError as error:
        raise _from_file(source, error) from None
    path = PathGeometry(built.path_points(), device, dtype)
    goal_radius = float(built.goal_radius)
    goal = path.goal.double().cpu().tolist()
    x0, y0, x1, y1 = (float(b) for b in built.bounds)
    field_arrays: tuple[np.ndarray, ...] = ()
    field_tensors: tuple[torch.Tensor, ...] = ()
    field_values: tuple[Any, ...] = ()
    if field is not None:
        field_arrays = tuple(field.arrays())
        field_tensors = tuple(torch.tensor(a, device=device) for a in field_arrays[:3])
    if config.version == 1:
        field_values = tuple(
            _field_task_kernels.FieldTaskParams.from_config(
                config,
                goal,
                goal_radius,
                task.robots_needed(n_agents, config.success_fraction),
                path.length,
            )
        )
    return BuiltMap(
        scenario=built,
        source=source,
        seed=checked if seeded else None,
        segments=np.array(built.wall_segments(), dtype=np.float64).reshape(-1, 4),
        path=path,
        goal_radius=goal_radius,
        bounds=(x0, y0, x1, y1),
        field=field,
        field_arrays=field_arrays,
        field_tensors=field_tensors,
        # a plain tuple of the TaskParams: what task_step takes (it rebuilds them by name)
        task_values=tuple(
            _task_kernels.TaskParams.from_config(config, goal, goal_radius, path.length)
        ),
        field_values=field_values,
    )


def _scenario_and_field(
    source: ScenarioSource, seed: int, n_agents: int, config: FlockConfig, dtype: torch.dtype
) -> tuple[Scenario, NavigationField | None]:
    """The scenario built for this population, and its navigation field (flock_v1; else
    None)."""
    built = scenarios.make(source, n_agents=n_agents, seed=seed, robot_radius=config.robot_radius)
    built.check_resolution(config.max_linear_speed * config.dt, torch.finfo(dtype).eps)
    if config.version != 1:
        return built, None
    built = fit_goal(
        built,
        task.robots_needed(n_agents, config.success_fraction),
        config.robot_radius,
        config.neighbour_spacing,
        describe(source),
        registered=isinstance(source, str) and source in scenarios.names(),
    )
    return built, build_field(built, config.robot_radius)


def describe(scenario: object) -> str:
    """A scenario source in an error message: its name or path, or the object's name."""
    if isinstance(scenario, Scenario):
        return f"{scenario.name!r} (a Scenario object)"
    return repr(os.fspath(scenario)) if isinstance(scenario, os.PathLike) else repr(scenario)


def _from_file(scenario: object, error: ValueError) -> ValueError:
    """`error` about a scenario built from a file, prefixed with the file's path unless it
    names it already: the scenario's own name comes from the file's properties.name, which
    can be anything, so it alone does not say which file is wrong."""
    if isinstance(scenario, Scenario) or not isinstance(scenario, str | os.PathLike):
        return error
    path = os.fspath(scenario)
    if not os.path.isfile(path) or path in str(error):
        return error
    return ValueError(f"{path}: {error}")
