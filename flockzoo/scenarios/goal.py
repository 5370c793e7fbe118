"""Goal regions that can hold the flock (flock_v1's success test).

flock_v1 succeeds when a fraction of the robots (`FlockConfig.success_fraction`, 0.9 by
default) is inside the goal region, so the region must hold that many robots at the flock's
spacing. The measure: robots at the preferred neighbour distance d (`neighbour_spacing`, at
least a body diameter) packed hexagonally take (sqrt(3) / 2) d^2 each; the region holds
them when the part of the goal disc where a robot centre may be (free space shrunk by the
body radius) is at least that large.

Built-in and procedural maps are sized by rules (`flockzoo.scenarios.builtin.goal_radius`)
written for flock_v0's centroid test; under flock_v1 their goal disc grows to the radius
whose region holds `ROOM` times the packed flock, so that arriving is a matter of driving,
not of packing perfectly. A map from a file or a `Scenario` object is the user's own
geometry: it is refused, naming the radius it needs, instead of being changed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from shapely.geometry import Point

from flockzoo.geometry import Scenario

ROOM = 1.5
"""Area factor of a built-in map's flock_v1 goal region over the hexagonally packed robots."""

_MAX_GROWTH = 1000.0
"""[m] Upper end of the radius search (far beyond any arena's size)."""


def flock_spacing(robot_radius: float, neighbour_spacing: float) -> float:
    """Centre distance [m] of robots packed in the goal: the preferred neighbour distance, at
    least a body diameter."""
    return max(neighbour_spacing, 2.0 * robot_radius)


def packed_area(robots: int, spacing: float) -> float:
    """[m^2] `robots` robots at centre distance `spacing` in a hexagonal packing."""
    return robots * math.sqrt(3.0) / 2.0 * spacing * spacing


def goal_capacity(
    scenario: Scenario, robot_radius: float, radius: float | None = None, shrunk: Any = None
) -> float:
    """[m^2] Where a robot centre may be inside the goal disc (of `radius`, default the
    scenario's): the disc intersected with free space shrunk by the body radius (`shrunk`,
    when the caller has it already)."""
    disc = Point(scenario.goal).buffer(scenario.goal_radius if radius is None else radius)
    if shrunk is None:
        shrunk = scenario.free_space.buffer(-robot_radius)
    return float(disc.intersection(shrunk).area)


def radius_needed(scenario: Scenario, area: float, robot_radius: float) -> float:
    """[m] The smallest goal radius (to 1 mm) whose capacity is at least `area`, or inf when
    no disc around the goal reaches it."""
    shrunk = scenario.free_space.buffer(-robot_radius)

    def capacity(radius: float) -> float:
        return goal_capacity(scenario, robot_radius, radius, shrunk)

    low, high = 0.0, scenario.goal_radius
    while capacity(high) < area:
        low, high = high, 2.0 * high
        if high > _MAX_GROWTH:
            return math.inf
    while high - low > 1e-3:
        middle = 0.5 * (low + high)
        if capacity(middle) >= area:
            high = middle
        else:
            low = middle
    return high


def fit_goal(
    scenario: Scenario,
    robots: int,
    robot_radius: float,
    neighbour_spacing: float,
    source: str,
    registered: bool,
) -> Scenario:
    """`scenario` with a goal region that holds `robots` robots (module docstring).

    Args:
        robots: robots that must fit (`flockzoo.task.robots_needed`).
        source: how the map is named in an error (its file path or name).
        registered: the map is a built-in or procedural one (its goal may grow).

    Raises:
        ValueError: the map is the user's and its goal region is too small (the message
            names `source` and the radius needed), or no radius can hold the flock.
    """
    spacing = flock_spacing(robot_radius, neighbour_spacing)
    area = packed_area(robots, spacing)
    have = goal_capacity(scenario, robot_radius)
    if registered:
        want = ROOM * area
        if have >= want:
            return scenario
        radius = radius_needed(scenario, want, robot_radius)
        if math.isfinite(radius):
            return dataclasses.replace(scenario, goal_radius=radius)
    elif have >= area:
        return scenario
    needed = radius_needed(scenario, area, robot_radius)
    hint = (
        f"a goal_radius of at least {needed:.2f} m"
        if math.isfinite(needed)
        else "a goal in a larger open space"
    )
    raise ValueError(
        f"scenario {source}: its goal region (radius {scenario.goal_radius:g} m) holds "
        f"{have:.2f} m^2 of robot centres, but flock_v1's success needs {robots} robots inside "
        f"it at {spacing:g} m spacing ({area:.2f} m^2): give it {hint}, or lower "
        "success_fraction"
    )
