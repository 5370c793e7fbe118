"""The built-in scenarios: `open`, `corridor` (and its mirror `corridor_right`), `obstacles`,
`warehouse`, `doorway`.

Why they are sized this way (docs/scenarios.md): a TurtleBot3 moves at most 0.22 m/s, i.e.
0.022 m per 0.1 s step, so a well-aligned flock at full speed covers about 11 m in 500 steps.
Every built-in path is `8 m + spawn_side / 2` long from the spawn centre (about 9 m at
n = 9, 10.5 m at n = 100), so the flock centroid can reach the goal region in roughly half of
`max_cycles = 1000`. The spawn region is a square whose side grows with `ceil(sqrt(n))`
so that the spawn grid (pitch `2 r + 0.2` m) always holds `ceil(sqrt(n))**2 >= n` robots,
the goal radius grows with it (a large flock's centroid is a coarse target), and each arena
grows around them, so any n (100 included) fits every scenario. See `docs/scenarios.md` for
the resulting sizes.

All coordinates are metres with the arena's lower-left bounding-box corner at the origin.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import unary_union

from flockzoo.geometry import Scenario
from flockzoo.scenarios.registry import register

SPAWN_CELL_ROOM = 0.24
"""Spawn-square side [m] per robot per row beyond its diameter (cell 0.45 m for r = 0.105)."""
SPAWN_MARGIN = 0.4
"""Extra spawn-square side [m]; with `SPAWN_CELL_ROOM` it guarantees k x k grid cells."""
PATH_BASE = 8.0
"""Path length [m] beyond half the spawn side: the distance the flock's front must cover."""
MIN_GOAL_RADIUS = 1.0
"""Goal radius [m] of small flocks; large flocks get half the spawn side."""


def spawn_side(n_agents: int, robot_radius: float) -> float:
    """Side [m] of the square spawn region for `n_agents` robots.

    `ceil(sqrt(n)) * (2 r + 0.24) + 0.4`: 1.75 m at n = 9, 4.9 m at n = 100 (r = 0.105).
    With the default spawn clearance and jitter (pitch `2 r + 0.2`) a square of this side
    holds at least `ceil(sqrt(n))` cells per row, whatever the radius.
    """
    k = math.ceil(math.sqrt(n_agents))
    return k * (2.0 * robot_radius + SPAWN_CELL_ROOM) + SPAWN_MARGIN


def path_length(n_agents: int, robot_radius: float) -> float:
    """Default path length [m] from spawn centre to goal: `8 + spawn_side / 2`."""
    return PATH_BASE + 0.5 * spawn_side(n_agents, robot_radius)


def goal_radius(n_agents: int, robot_radius: float) -> float:
    """Default goal radius [m]: `max(1, spawn_side / 2)`."""
    return max(MIN_GOAL_RADIUS, 0.5 * spawn_side(n_agents, robot_radius))


def _square(centre: tuple[float, float], side: float) -> Polygon:
    x, y = centre
    h = 0.5 * side
    return box(x - h, y - h, x + h, y + h)


@register("open")
def build_open(n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """Rectangle arena, no obstacles, straight path along +x.

    The baseline task: flock and travel. 1 m of wall behind the spawn square, 1 m beyond the
    goal disc, height `max(6, spawn_side + 3)` m.
    """
    s, length, g = (
        spawn_side(n_agents, robot_radius),
        path_length(n_agents, robot_radius),
        goal_radius(n_agents, robot_radius),
    )
    height = max(6.0, s + 3.0)
    start = (1.0 + 0.5 * s, 0.5 * height)
    goal = (start[0] + length, start[1])
    return Scenario(
        name="open",
        arena=box(0.0, 0.0, goal[0] + g + 1.0, height),
        obstacles=(),
        path=LineString([start, goal]),
        spawn_region=_square(start, s),
        goal_radius=g,
    )


@register("corridor")
def build_corridor(n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """L-shaped corridor with one 90 degree left bend; the path follows its centreline.

    Width `max(2.5, spawn_side + 1)` m; the first leg (spawn centre to bend) is
    `4 + spawn_side / 2` m, the second 4 m, so the path length matches the other scenarios.
    The flock must turn together: the alignment reference (path tangent) turns 90 degrees at
    the bend.
    """
    return _corridor("corridor", n_agents, robot_radius, turn=1.0)


@register("corridor_right")
def build_corridor_right(n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """`corridor`'s mirror image: the same L-shaped corridor with a 90 degree right bend.

    Why: a policy trained on `corridor` alone can win it with a left lean instead of a skill
    for bends (docs/results.md found one); the pair measures a bend both ways.
    """
    return _corridor("corridor_right", n_agents, robot_radius, turn=-1.0)


def _corridor(name: str, n_agents: int, robot_radius: float, turn: float) -> Scenario:
    """The corridor of `build_corridor`, bending left (`turn` = 1) or right (-1)."""
    s, g = spawn_side(n_agents, robot_radius), goal_radius(n_agents, robot_radius)
    width = max(2.5, s + 1.0)
    leg1 = 0.5 * (PATH_BASE + s)
    leg2 = 0.5 * PATH_BASE
    end = turn * (leg2 + g + 0.5)
    centreline = LineString([(-(0.5 * s + 0.5), 0.0), (leg1, 0.0), (leg1, end)])
    arena = centreline.buffer(0.5 * width, cap_style="flat", join_style="mitre")
    path = LineString([(0.0, 0.0), (leg1, 0.0), (leg1, turn * leg2)])
    spawn = _square((0.0, 0.0), s)
    dx, dy = -arena.bounds[0], -arena.bounds[1]
    arena = affinity.translate(arena, dx, dy)
    path = affinity.translate(path, dx, dy)
    spawn = affinity.translate(spawn, dx, dy)
    return Scenario(
        name=name, arena=arena, obstacles=(), path=path, spawn_region=spawn, goal_radius=g
    )


OBSTACLE_DENSITY = 1.0 / 9.0
"""Target obstacles per m^2 of arena in the `obstacles` scenario."""
OBSTACLE_GAP = 0.6
"""Minimum gap [m] between two obstacles, and between an obstacle and a wall: about three
robot diameters, so no pocket or passage is too narrow to leave."""


def _random_obstacle(rng: np.random.Generator, centre: tuple[float, float]) -> Polygon:
    """A rotated rectangle (0.4-1.4 m sides) or a disc (0.25-0.7 m radius, 24-gon)."""
    if rng.uniform() < 0.5:
        w, h = rng.uniform(0.4, 1.4, size=2)
        rect = box(-0.5 * w, -0.5 * h, 0.5 * w, 0.5 * h)
        rect = affinity.rotate(rect, rng.uniform(0.0, 180.0), origin=(0.0, 0.0))
        return affinity.translate(rect, *centre)
    return Point(centre).buffer(rng.uniform(0.25, 0.7), quad_segs=6)


@register("obstacles", seeded=True)
def build_obstacles(n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """Rectangle arena with seeded random obstacles and a seeded dog-leg path.

    Everything random comes from `np.random.default_rng(seed)`: same seed, same world;
    different seeds, different worlds. The path goes from the spawn centre to a waypoint
    halfway along, offset sideways by up to 1.5 m, then to the goal. Obstacles (about one per
    9 m^2) are rejection-sampled so that they stay `OBSTACLE_GAP` from each other and from
    the walls, 0.5 m from the spawn square and the goal disc, and `max(1, spawn_side / 4)`
    m from the path on each side; the path is therefore always in free space. Arena height
    `max(8, spawn_side + 5)` m.
    """
    rng = np.random.default_rng(seed)
    s, length, g = (
        spawn_side(n_agents, robot_radius),
        path_length(n_agents, robot_radius),
        goal_radius(n_agents, robot_radius),
    )
    clear = max(1.0, 0.25 * s)
    height = max(8.0, s + 5.0)
    start = (1.0 + 0.5 * s, 0.5 * height)
    goal = (start[0] + length, start[1])
    width = goal[0] + g + 1.0
    offset = rng.uniform(-1.0, 1.0) * min(1.5, 0.5 * height - clear - 1.5)
    path = LineString([start, (start[0] + 0.5 * length, start[1] + offset), goal])
    arena = box(0.0, 0.0, width, height)
    spawn = _square(start, s)

    keep_out = unary_union([spawn.buffer(0.5), Point(goal).buffer(g + 0.5), path.buffer(clear)])
    inner = arena.buffer(-OBSTACLE_GAP)
    shapely.prepare(keep_out)
    shapely.prepare(inner)
    target = round(OBSTACLE_DENSITY * arena.area)
    obstacles: list[Polygon] = []
    for _ in range(60 * target):
        if len(obstacles) >= target:
            break
        centre = (rng.uniform(0.0, width), rng.uniform(0.0, height))
        candidate = _random_obstacle(rng, centre)
        if not inner.contains(candidate) or keep_out.intersects(candidate):
            continue
        if any(candidate.distance(other) < OBSTACLE_GAP for other in obstacles):
            continue
        obstacles.append(candidate)
    return Scenario(
        name="obstacles",
        arena=arena,
        obstacles=tuple(obstacles),
        path=path,
        spawn_region=spawn,
        goal_radius=g,
    )


RACK_DEPTH = 0.4
"""Rack thickness [m] along the main cross-aisle."""
RACK_LENGTH = 3.0
"""Rack length [m] across the main cross-aisle."""
AISLE_WIDTH = 1.0
"""Width [m] of the aisles between racks."""
SIDE_AISLE = 1.0
"""Width [m] of the aisles between the rack ends and the long walls."""


@register("warehouse")
def build_warehouse(n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """Rack aisles: a staging area, then a field of racks split by a main cross-aisle.

    Robots spawn in the open staging area at the west end; the path runs straight east down
    the main cross-aisle (width `max(2.5, 0.6 spawn_side + 1.5)` m, narrower than a large
    flock) to the goal near the east wall. On both sides of the cross-aisle stand columns of
    long thin racks (0.4 m x 3 m) with 1.0 m aisles between them, from 0.5 m past the spawn
    square to 1 m from the east wall, except racks that would come within 0.2 m of the goal
    disc; 1 m side aisles run along the long walls. The flock passes a row of openings it
    must not wander into.
    """
    s, length, g = (
        spawn_side(n_agents, robot_radius),
        path_length(n_agents, robot_radius),
        goal_radius(n_agents, robot_radius),
    )
    cross = max(2.5, 0.6 * s + 1.5)
    height = cross + 2.0 * (RACK_LENGTH + SIDE_AISLE)
    start = (0.5 + 0.5 * s, 0.5 * height)
    goal = (start[0] + length, start[1])
    width = goal[0] + g + 1.0
    field_start, field_end = 0.5 + s + 0.5, width - SIDE_AISLE
    goal_clear = Point(goal).buffer(g + 0.2)
    racks: list[Polygon] = []
    x = field_start
    while x + RACK_DEPTH <= field_end + 1e-9:
        for y0 in (SIDE_AISLE, height - SIDE_AISLE - RACK_LENGTH):
            rack = box(x, y0, x + RACK_DEPTH, y0 + RACK_LENGTH)
            if not rack.intersects(goal_clear):
                racks.append(rack)
        x += RACK_DEPTH + AISLE_WIDTH
    return Scenario(
        name="warehouse",
        arena=box(0.0, 0.0, width, height),
        obstacles=tuple(racks),
        path=LineString([start, goal]),
        spawn_region=_square(start, s),
        goal_radius=g,
    )


WALL_THICKNESS = 0.2
"""Thickness [m] of the dividing wall in the `doorway` scenario."""


@register("doorway")
def build_doorway(n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """Two rooms joined by a door halfway along a straight path: a bottleneck.

    Same arena as `open`; a 0.2 m wall across it halfway along the path, with a door of
    width `max(1.5, spawn_side / 2)` m centred on the path. The flock must narrow to pass.
    """
    s, length, g = (
        spawn_side(n_agents, robot_radius),
        path_length(n_agents, robot_radius),
        goal_radius(n_agents, robot_radius),
    )
    height = max(6.0, s + 3.0)
    start = (1.0 + 0.5 * s, 0.5 * height)
    goal = (start[0] + length, start[1])
    door = max(1.5, 0.5 * s)
    x0 = start[0] + 0.5 * length - 0.5 * WALL_THICKNESS
    x1 = x0 + WALL_THICKNESS
    walls = (box(x0, 0.0, x1, 0.5 * (height - door)), box(x0, 0.5 * (height + door), x1, height))
    return Scenario(
        name="doorway",
        arena=box(0.0, 0.0, goal[0] + g + 1.0, height),
        obstacles=walls,
        path=LineString([start, goal]),
        spawn_region=_square(start, s),
        goal_radius=g,
    )
