"""Lower bounds on what any policy can score, to read the evaluation tables against.

A flock's navigation time ends when its centroid enters the goal disc. The centroid moves no
faster than the fastest robot (it is their mean), so no controller, learned or hand-tuned,
arrives sooner than (distance from the centroid at reset to the goal disc) / v_max. When a
baseline's time sits on this bound there is nothing left to beat on time, only on contacts.
"""

from __future__ import annotations

import os

from shapely.geometry import Point

from flockzoo.config import FlockConfig
from flockzoo.geometry import Scenario
from flockzoo.scenarios import make


def navigation_time_bound(
    scenario: str | os.PathLike[str] | Scenario,
    n_agents: int,
    config: FlockConfig | None = None,
) -> float:
    """Seconds below which no flock of `n_agents` reaches the goal of `scenario`.

    The straight-line distance from the centroid of the spawn region (where the reset
    centroid sits, up to the spawn jitter) to the goal disc, over the maximum linear speed.
    Straight lines ignore walls, so the bound is tight on open paths and loose where the
    path bends (the `corridor`).
    """
    config = config or FlockConfig()
    world = make(scenario, n_agents=n_agents, robot_radius=config.robot_radius)
    goal = Point(world.path.coords[-1])
    distance = max(0.0, world.spawn_region.centroid.distance(goal) - world.goal_radius)
    return distance / config.max_linear_speed
