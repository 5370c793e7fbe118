"""Spawn placement: initial poses for n robots, non-overlapping, deterministic from an rng.

Why this algorithm (details in `flockzoo.geometry.packing`): the spawn area
(`spawn_region` intersected with free space) is covered once by a square grid of cells of
pitch `2 (r + clearance + jitter)` (0.41 m for the TurtleBot3 defaults), keeping only cells
whose whole jitter disc keeps a body `clearance` inside the area. The cells are cached on the
scenario per robot size, so a reset only draws: n distinct cells, an offset inside each cell's
jitter disc and a heading. Overlap is impossible by construction (centres stay at least
`2 (r + clearance)` apart), the capacity is exact, and the cost is a few microseconds
at n = 100, independent of how full the region is.

The rng is the only randomness (never the global numpy state), so equal generator states give
identical poses.
"""

from __future__ import annotations

import numbers

import numpy as np

from flockzoo.geometry import DEFAULT_CLEARANCE, DEFAULT_JITTER, Scenario


def spawn_capacity(
    scenario: Scenario,
    robot_radius: float,
    clearance: float = DEFAULT_CLEARANCE,
    *,
    jitter: float = DEFAULT_JITTER,
) -> int:
    """How many robots of radius `robot_radius` [`spawn_poses`][flockzoo.scenarios.spawn_poses] can
    place in `scenario`."""
    return len(scenario.spawn_cells(robot_radius, clearance, jitter))


def spawn_poses(
    scenario: Scenario,
    n_agents: int,
    robot_radius: float,
    rng: np.random.Generator,
    clearance: float = DEFAULT_CLEARANCE,
    *,
    jitter: float = DEFAULT_JITTER,
) -> np.ndarray:
    """Draw initial poses for `n_agents` robots inside the scenario's spawn area.

    Args:
        scenario: where to spawn (its `spawn_region` intersected with free space).
        n_agents: number of robots, >= 1.
        robot_radius: body radius r [m].
        rng: the only source of randomness; consumed in a fixed order.
        clearance: minimum gap [m] between a body and the spawn area's boundary; two bodies
            are at least `2 * clearance` apart.
        jitter: radius [m] of each robot's random offset around its cell centre.

    Returns:
        float64 array of shape (n_agents, 3): `[x, y, theta]`, theta uniform in [-pi, pi).

    Raises:
        ValueError: `n_agents` < 1, or more robots than the spawn area holds (the message
            states the capacity).
    """
    if not isinstance(n_agents, numbers.Integral) or isinstance(n_agents, bool) or n_agents < 1:
        raise ValueError(f"n_agents must be an int >= 1, got {n_agents!r}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), "
            f"got {type(rng).__name__}"
        )
    cells = scenario.spawn_cells(robot_radius, clearance, jitter)  # (C, 2)
    capacity = len(cells)
    if n_agents > capacity:
        raise ValueError(
            f"scenario {scenario.name!r}: spawn region holds at most {capacity} robots of "
            f"radius {robot_radius} m (capacity {capacity}, clearance {clearance} m), "
            f"asked for {n_agents}"
        )
    n = int(n_agents)
    chosen = rng.choice(capacity, size=n, replace=False)  # (n,)
    angle = rng.uniform(0.0, 2.0 * np.pi, size=n)
    # sqrt of a uniform gives a uniform density over the jitter disc
    radius = jitter * np.sqrt(rng.uniform(0.0, 1.0, size=n))
    theta = rng.uniform(-np.pi, np.pi, size=n)
    poses = np.empty((n, 3), dtype=np.float64)
    poses[:, 0] = cells[chosen, 0] + radius * np.cos(angle)
    poses[:, 1] = cells[chosen, 1] + radius * np.sin(angle)
    poses[:, 2] = theta
    return poses
