"""The `procedural` scenario family: seeded random maps for training and held-out evaluation.

One registered name, `procedural`, stands for an unbounded set of maps: its seed (the env's
`scenario_seed`) picks a *kind* and then draws that kind's sizes, widths, angles and path.
Each kind is also registered alone as `procedural_<kind>`; for every seed
`make("procedural", n, seed)` equals `make(f"procedural_{kind_of(seed)}", n, seed)`.

Kinds ([`KINDS`][flockzoo.scenarios.procedural.KINDS]):

* `corridor`: a corridor with 1 to 3 bends of random angle (35 to 120 degrees, left or right).
* `zigzag`: a straight entry leg, then 2 to 5 legs alternating +a / -a (a in 25-60 degrees).
* `doorways`: a hall crossed by 1 to 3 walls, each with a door at a random height; the path
  passes every door straight on and runs diagonally between them.
* `field`: a hall with a random density of rotated boxes and discs around a path through
  1 to 3 random waypoints.
* `aisles`: rack rows parallel to the path with aisles between them and 1 or 2
  cross-aisles; the path runs down one aisle and usually turns through a cross-aisle into
  another.

Sizing follows the built-ins (docs/scenarios.md, `flockzoo.scenarios.builtin`): the spawn
square has side [`spawn_side`][flockzoo.scenarios.spawn_side] (it grows with `ceil(sqrt(n))`), the
goal radius is [`goal_radius`][flockzoo.scenarios.goal_radius], and the path is
`uniform(8, 10.5) + spawn_side / 2` m long (an `aisles` turn may add up to 2.5 m), so a
well-aligned flock at 0.22 m/s reaches the goal in about half of `max_cycles = 1000`. The
spawn square always sits in open space at least 0.5 m from every wall; corridors and aisles are
at least `max(2, spawn_side / 2 + 1.2)` m wide, so the flock can pass but a large flock has
to narrow.

Randomness: only `numpy.random.Generator` objects built from the seed, never the global
state. Stream 0 of `SeedSequence(seed)` picks the kind; stream `1 + attempt` draws the
geometry. A draw that fails a check (its own, or
[`Scenario.validate`][flockzoo.geometry.Scenario.validate] for the population) is redrawn from the
next stream, at most [`MAX_DRAWS`][flockzoo.scenarios.procedural.MAX_DRAWS] times, then a
`ValueError` says so. Same (seed, n, robot radius), same map.

Held-out seeds: training recipes draw `scenario_seed` below
[`EVAL_SEED_START`][flockzoo.scenarios.procedural.EVAL_SEED_START]; evaluation sets use seeds from
it upwards (`eval_seeds(count)`), so an evaluated map is never a training map.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import nearest_points, unary_union

from flockzoo.geometry import Scenario
from flockzoo.scenarios.builtin import PATH_BASE, goal_radius, spawn_side
from flockzoo.scenarios.registry import register

KINDS = ("corridor", "zigzag", "doorways", "field", "aisles")
"""The map kinds, in the order stream 0 of the seed indexes them."""

MAX_DRAWS = 24
"""Geometry draws per (seed, n) before the builder gives up with a `ValueError`."""

EVAL_SEED_START = 1_000_000
"""First seed reserved for evaluation; training recipes use `scenario_seed` below it."""

PATH_EXTRA = (0.0, 2.5)
"""Path length [m] beyond `PATH_BASE + spawn_side / 2`, drawn uniformly from this range."""

WALL = 0.2
"""Thickness [m] of the walls across a `doorways` hall."""

MIN_SEPARATION = 0.4
"""Least wall thickness [m] left between two legs of a corridor that do not meet."""


class _Redraw(ValueError):
    """A draw that does not meet its kind's own rules; the builder tries the next stream."""


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream,)))


def kind_of(seed: int) -> str:
    """The kind (one of [`KINDS`][flockzoo.scenarios.procedural.KINDS]) that `procedural` draws for
    `seed`."""
    seed = _check_seed(seed)
    return KINDS[int(_rng(seed, 0).integers(len(KINDS)))]


def eval_seeds(count: int, start: int = EVAL_SEED_START) -> list[int]:
    """`count` held-out seeds from `start` (default
    [`EVAL_SEED_START`][flockzoo.scenarios.procedural.EVAL_SEED_START]) upwards.

    Raises:
        ValueError: `count` < 1 or `start` below
            [`EVAL_SEED_START`][flockzoo.scenarios.procedural.EVAL_SEED_START].
    """
    if not isinstance(count, numbers.Integral) or isinstance(count, bool) or count < 1:
        raise ValueError(f"count must be an int >= 1, got {count!r}")
    if _check_seed(start) < EVAL_SEED_START:
        raise ValueError(
            f"start must be >= EVAL_SEED_START = {EVAL_SEED_START} (seeds below it are for "
            f"training), got {start}"
        )
    return list(range(int(start), int(start) + int(count)))


def _check_seed(seed: object) -> int:
    if not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    return int(seed)


# ------------------------------------------------------------------------------ sizes


class _Sizes:
    """Population-dependent sizes shared by every kind."""

    def __init__(self, n_agents: int, robot_radius: float, rng: np.random.Generator) -> None:
        self.s = spawn_side(n_agents, robot_radius)
        self.g = goal_radius(n_agents, robot_radius)
        self.length = PATH_BASE + 0.5 * self.s + rng.uniform(*PATH_EXTRA)
        """Target path length [m] from the spawn centre to the goal."""
        self.narrow = max(2.0, 0.5 * self.s + 1.2)
        """Narrowest corridor or aisle [m]."""
        self.wide = max(2.5, self.s + 1.0)
        """Width [m] of the built-in corridor: holds the spawn square with 0.5 m each side."""


def _width(rng: np.random.Generator, sizes: _Sizes) -> float:
    return float(rng.uniform(sizes.narrow, 1.25 * sizes.wide))


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def _polyline(headings: list[float], lengths: list[float]) -> np.ndarray:
    """Vertices (k + 1, 2) from the origin along `headings` [rad] for `lengths` [m]."""
    points = [np.zeros(2)]
    for heading, length in zip(headings, lengths, strict=True):
        points.append(points[-1] + length * _unit(heading))
    return np.array(points)


def _split(rng: np.random.Generator, total: float, minima: list[float]) -> list[float]:
    """Lengths >= `minima` summing to `total`; the slack is shared at random."""
    slack = total - sum(minima)
    if slack < 0.0:
        raise _Redraw(f"legs need {sum(minima):.2f} m, the path has {total:.2f} m")
    share = rng.dirichlet(np.ones(len(minima)))
    return [m + slack * float(p) for m, p in zip(minima, share, strict=True)]


ARC_STEP = math.radians(15.0)
"""Largest turn [rad] between two consecutive segments of a rounded path bend."""


def _fillet(points: np.ndarray, radius: float) -> LineString:
    """The polyline `points` with every bend rounded by an arc of at most `radius` [m].

    Why: a robot's reference direction is the tangent at its nearest path point, and a point
    whose nearest path point is a sharp vertex gets the tangent *before* the bend; on the
    outside of a sharp bend that tangent points into the wall. Arcs of segments at most
    `ARC_STEP` apart turn the reference gradually. An arc may use at most 45 % of an inner
    leg (90 % of the first or last), so neighbouring arcs never overlap.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        return LineString(pts)
    seg = np.diff(pts, axis=0)  # (P - 1, 2)
    lengths = np.linalg.norm(seg, axis=1)
    dirs = seg / lengths[:, None]
    out = [pts[0]]
    for k in range(1, len(pts) - 1):
        d0, d1 = dirs[k - 1], dirs[k]
        turn = math.atan2(d0[0] * d1[1] - d0[1] * d1[0], float(d0 @ d1))  # signed, (-pi, pi]
        if abs(turn) < 1e-6 or abs(turn) > math.pi - 1e-3:
            out.append(pts[k])
            continue
        half = math.tan(0.5 * abs(turn))
        share_prev = 0.9 if k == 1 else 0.45
        share_next = 0.9 if k == len(pts) - 2 else 0.45
        rho = min(radius, share_prev * lengths[k - 1] / half, share_next * lengths[k] / half)
        begin = pts[k] - rho * half * d0
        centre = begin + rho * math.copysign(1.0, turn) * np.array([-d0[1], d0[0]])
        angle0 = math.atan2(begin[1] - centre[1], begin[0] - centre[0])
        steps = max(2, math.ceil(abs(turn) / ARC_STEP))
        for i in range(steps + 1):
            angle = angle0 + turn * i / steps
            out.append(centre + rho * np.array([math.cos(angle), math.sin(angle)]))
    out.append(pts[-1])
    return LineString(out)


def _to_origin(
    arena: Polygon, obstacles: list[Polygon], path: LineString, spawn: Polygon
) -> tuple[Polygon, tuple[Polygon, ...], LineString, Polygon]:
    """Translate everything so that the arena's bounding box starts at (0, 0)."""
    dx, dy = -arena.bounds[0], -arena.bounds[1]
    return (
        affinity.translate(arena, dx, dy),
        tuple(affinity.translate(o, dx, dy) for o in obstacles),
        affinity.translate(path, dx, dy),
        affinity.translate(spawn, dx, dy),
    )


def _scenario(
    name: str,
    arena: Polygon,
    obstacles: list[Polygon],
    path: LineString,
    spawn: Polygon,
    goal_r: float,
) -> Scenario:
    arena, obstacles_t, path, spawn = _to_origin(arena, obstacles, path, spawn)
    return Scenario(
        name=name,
        arena=arena,
        obstacles=obstacles_t,
        path=path,
        spawn_region=spawn,
        goal_radius=goal_r,
    )


# --------------------------------------------------------------------------- corridors


def _corridor_map(name: str, vertices: np.ndarray, width: float, sizes: _Sizes) -> Scenario:
    """A corridor of `width` along `vertices` (start at the origin heading +x).

    A spawn room (the spawn square plus 0.5 m on every side) surrounds the start, the corridor
    continues `goal_radius + 0.5` m past the goal, and bends are rounded (walls and path,
    the path with radius `width / 2`; the last leg grows by what the arcs save). See
    `_check_legs` for the shapes that are redrawn.
    """
    s, g = sizes.s, sizes.g
    last = vertices[-1] - vertices[-2]
    last = last / np.linalg.norm(last)
    # the arcs shorten the path: lengthen the last leg by as much
    short = LineString(vertices).length - _fillet(vertices, 0.5 * width).length
    vertices = np.vstack([vertices[:-1], vertices[-1] + short * last])
    path = _fillet(vertices, 0.5 * width)
    beyond = vertices[-1] + (g + 0.5) * last
    centreline = np.vstack([vertices, beyond])
    room = box(-0.5 * s - 0.5, -0.5 * s - 0.5, 0.5 * s + 0.5, 0.5 * s + 0.5)
    _check_legs(centreline, width, room)
    corridor = LineString(centreline).buffer(
        0.5 * width, cap_style="flat", join_style="round", quad_segs=4
    )
    arena = unary_union([room, corridor])
    if not isinstance(arena, Polygon) or arena.interiors:
        raise _Redraw("the corridor crosses itself")
    arena = shapely.simplify(arena, 1e-6)
    spawn = box(-0.5 * s, -0.5 * s, 0.5 * s, 0.5 * s)
    return _scenario(name, arena, [], path, spawn, g)


def _check_legs(centreline: np.ndarray, width: float, room: Polygon) -> None:
    """Redraw a corridor that comes back near itself.

    Two legs that do not share a vertex must be `width + MIN_SEPARATION` apart, unless the
    path between their closest points is at most `width` longer than the straight line (a
    jog: the two legs are joined by a short one, not folded back). Legs after the second
    keep `width / 2 + MIN_SEPARATION` from the spawn room.
    """
    legs = [LineString(centreline[k : k + 2]) for k in range(len(centreline) - 1)]
    line = LineString(centreline)
    for i in range(len(legs)):
        for j in range(i + 2, len(legs)):
            p, q = nearest_points(legs[i], legs[j])
            gap = p.distance(q)
            if gap >= width + MIN_SEPARATION:
                continue
            along = line.project(q) - line.project(p)
            if along - gap > width:
                raise _Redraw(f"legs {i} and {j} of the corridor come {gap:.2f} m close")
    for k, leg in enumerate(legs[2:], start=2):
        if room.distance(leg) < 0.5 * width + MIN_SEPARATION:
            raise _Redraw(f"leg {k} of the corridor comes back to the spawn room")


def _first_leg(sizes: _Sizes, width: float) -> float:
    """Shortest entry leg [m]: out of the spawn room, then half a width before turning."""
    return 0.5 * sizes.s + 0.5 + 0.5 * width


def draw_corridor(
    n_agents: int, robot_radius: float, rng: np.random.Generator, name: str = "procedural_corridor"
) -> Scenario:
    """A corridor with 1 to 3 bends of random angle (35-120 degrees) and side.

    Width `uniform(max(2, spawn_side / 2 + 1.2), 1.25 max(2.5, spawn_side + 1))` m, legs at
    least `max(2, width)` m; the path is the centreline.
    """
    sizes = _Sizes(n_agents, robot_radius, rng)
    # no wider than leaves room for one bend: first leg + one leg of max(2, width)
    most = (sizes.length - 0.5 * sizes.s - 0.5) / 1.5
    width = max(sizes.narrow, min(_width(rng, sizes), most))
    first = _first_leg(sizes, width)
    leg_min = max(2.0, width)
    bends = int(rng.integers(1, 4))
    bends = max(1, min(bends, int((sizes.length - first) // leg_min)))
    turns = rng.uniform(math.radians(35.0), math.radians(120.0), size=bends)
    turns *= rng.choice([-1.0, 1.0], size=bends)
    headings = [0.0, *np.cumsum(turns).tolist()]
    lengths = _split(rng, sizes.length, [first] + [leg_min] * bends)
    return _corridor_map(name, _polyline(headings, lengths), width, sizes)


def draw_zigzag(
    n_agents: int, robot_radius: float, rng: np.random.Generator, name: str = "procedural_zigzag"
) -> Scenario:
    """An entry leg along +x, then 2 to 5 legs alternating +a and -a (a in 25-60 degrees).

    Width `uniform(max(2, spawn_side / 2 + 1.2), max(2.5, spawn_side + 1))` m. Every inner
    zig leg is long enough that the legs before and after it (parallel) keep a wall between
    them, so the flock turns by `2 a` at every vertex; large flocks get fewer zigs.
    """
    sizes = _Sizes(n_agents, robot_radius, rng)
    width = float(rng.uniform(sizes.narrow, max(sizes.narrow, sizes.wide)))
    first = 0.5 * sizes.s + 0.8
    a = math.radians(rng.uniform(25.0, 60.0))
    # zig legs k and k + 2 are parallel, ell_(k+1) sin(2a) apart: keep a wall between them
    inner = (width + MIN_SEPARATION + 0.2) / math.sin(2.0 * a)
    outer = max(1.5, 0.6 * width)
    room = sizes.length - first - 2.0 * outer
    zigs = int(rng.integers(2, 6))
    zigs = max(2, min(zigs, 2 + int(room // inner)))
    sign = float(rng.choice([-1.0, 1.0]))
    headings = [0.0] + [sign * a * (1 if k % 2 == 0 else -1) for k in range(zigs)]
    minima = [first, outer] + [inner] * (zigs - 2) + [outer]
    lengths = _split(rng, sizes.length, minima)
    return _corridor_map(name, _polyline(headings, lengths), width, sizes)


# ---------------------------------------------------------------------------- doorways


def draw_doorways(
    n_agents: int, robot_radius: float, rng: np.random.Generator, name: str = "procedural_doorways"
) -> Scenario:
    """A hall crossed by 1 to 3 walls (0.2 m), each with a door at a random height.

    Doors are `max(1.5, spawn_side / 2) * uniform(1, 1.6)` m wide; walls stand at least
    `max(2, spawn_side / 2 + 1)` m apart. The path crosses each door straight on (0.6 m
    either side), runs diagonally between doors, and ends at a goal of random height.
    """
    sizes = _Sizes(n_agents, robot_radius, rng)
    s, g = sizes.s, sizes.g
    height = max(6.0, s + 3.0) * float(rng.uniform(1.0, 1.4))
    start = np.array([1.0 + 0.5 * s, float(rng.uniform(0.5 * s + 1.0, height - 0.5 * s - 1.0))])
    span = sizes.length * 0.93  # the diagonals make the path longer than its x extent
    goal_x = start[0] + span
    gap = max(2.0, 0.5 * s + 1.0)
    x_lo, x_hi = start[0] + 0.5 * s + 1.0, goal_x - g - 0.6
    walls_max = max(1, min(3, int((x_hi - x_lo) // gap) + 1))
    count = int(rng.integers(1, walls_max + 1))
    if x_hi - x_lo < (count - 1) * gap:
        raise _Redraw("no room for the walls")
    slack = (x_hi - x_lo) - (count - 1) * gap
    xs = np.sort(rng.uniform(0.0, slack, size=count)) + x_lo + gap * np.arange(count)
    door = max(1.5, 0.5 * s) * float(rng.uniform(1.0, 1.6))
    margin = 0.5 * door + 0.5
    goal = np.array([goal_x, float(rng.uniform(g + 0.5, height - g - 0.5))])
    points = [start]
    walls: list[Polygon] = []
    for x in xs:
        y = float(rng.uniform(margin, height - margin))
        x0, x1 = x - 0.5 * WALL, x + 0.5 * WALL
        walls.append(box(x0, 0.0, x1, y - 0.5 * door))
        walls.append(box(x0, y + 0.5 * door, x1, height))
        points += [np.array([x0 - 0.6, y]), np.array([x1 + 0.6, y])]
    points.append(goal)
    path = _fillet(np.array(points), 1.0)
    if not sizes.length - 0.5 <= path.length <= sizes.length + 1.5:
        raise _Redraw(f"the doors make the path {path.length:.2f} m long")
    arena = box(0.0, 0.0, goal_x + g + 1.0, height)
    spawn = box(*(start - 0.5 * s), *(start + 0.5 * s))
    return _scenario(name, arena, walls, path, spawn, g)


# ------------------------------------------------------------------------------- field


def _blob(rng: np.random.Generator, centre: np.ndarray, scale: float) -> Polygon:
    """A rotated box (sides 0.4-1.4 m times `scale`) or a disc (0.25-0.7 m times `scale`)."""
    if rng.uniform() < 0.5:
        w, h = scale * rng.uniform(0.4, 1.4, size=2)
        rect = box(-0.5 * w, -0.5 * h, 0.5 * w, 0.5 * h)
        rect = affinity.rotate(rect, rng.uniform(0.0, 180.0), origin=(0.0, 0.0))
        return affinity.translate(rect, *centre)
    return Point(centre).buffer(scale * rng.uniform(0.25, 0.7), quad_segs=6)


def draw_field(
    n_agents: int, robot_radius: float, rng: np.random.Generator, name: str = "procedural_field"
) -> Scenario:
    """A hall with random obstacles around a path through 1 to 3 random waypoints.

    Density `uniform(1/14, 1/6)` obstacles per m^2, sizes scaled by `uniform(0.7, 1.3)`;
    obstacles keep 0.6 m from each other and the walls, 0.5 m from the spawn square and the
    goal disc, and `max(1, spawn_side / 4) * uniform(0.9, 1.3)` m from the path.
    """
    sizes = _Sizes(n_agents, robot_radius, rng)
    s, g = sizes.s, sizes.g
    height = max(8.0, s + 5.0) * float(rng.uniform(1.0, 1.3))
    clear = max(1.0, 0.25 * s) * float(rng.uniform(0.9, 1.3))
    start = np.array([1.0 + 0.5 * s, float(rng.uniform(0.5 * s + 1.0, height - 0.5 * s - 1.0))])
    stops = int(rng.integers(1, 4))
    lo, hi = clear + 0.3, height - clear - 0.3
    ys = np.empty(stops + 1)
    y = start[1]
    for k in range(stops + 1):  # each waypoint at most 2.5 m sideways of the one before
        y = ys[k] = rng.uniform(max(lo, y - 2.5), min(hi, y + 2.5))
    ys[-1] = float(np.clip(ys[-1], g + 0.5, height - g - 0.5))
    # waypoints at increasing fractions of the x span, so no leg turns back
    xs = np.concatenate([np.sort(rng.uniform(0.15, 0.85, size=stops)), [1.0]])
    target = sizes.length
    for _ in range(3):  # the rounded bends shorten the path: aim longer by what they save
        span = _fit_span(xs, ys, start[1], target)
        points = np.vstack([start, np.column_stack([start[0] + span * xs, ys])])
        path = _fillet(points, clear)
        target += sizes.length - path.length
    goal = points[-1]
    arena = box(0.0, 0.0, goal[0] + g + 1.0, height)
    spawn = box(*(start - 0.5 * s), *(start + 0.5 * s))
    density = float(rng.uniform(1.0 / 14.0, 1.0 / 6.0))
    scale = float(rng.uniform(0.7, 1.3))
    keep_out = unary_union([spawn.buffer(0.5), Point(goal).buffer(g + 0.5), path.buffer(clear)])
    inner = arena.buffer(-0.6)
    shapely.prepare(keep_out)
    shapely.prepare(inner)
    target = round(density * arena.area)
    width = arena.bounds[2]
    obstacles: list[Polygon] = []
    for _ in range(60 * target):
        if len(obstacles) >= target:
            break
        centre = np.array([rng.uniform(0.0, width), rng.uniform(0.0, height)])
        candidate = _blob(rng, centre, scale)
        if not inner.contains(candidate) or keep_out.intersects(candidate):
            continue
        if any(candidate.distance(other) < 0.6 for other in obstacles):
            continue
        obstacles.append(candidate)
    return _scenario(name, arena, obstacles, path, spawn, g)


def _fit_span(xs: np.ndarray, ys: np.ndarray, y0: float, length: float) -> float:
    """x span [m] for which the polyline from (0, y0) through (span * xs, ys) is `length`
    long."""
    dy = np.diff(np.concatenate([[y0], ys]))
    dx = np.diff(np.concatenate([[0.0], xs]))
    lo, hi = 0.0, length
    for _ in range(60):  # bisection: the length grows with the span
        mid = 0.5 * (lo + hi)
        if np.hypot(mid * dx, dy).sum() < length:
            lo = mid
        else:
            hi = mid
    if lo < 0.6 * length:
        raise _Redraw("the waypoints zig-zag too much for the path length")
    return lo


# ------------------------------------------------------------------------------ aisles


def _cross_aisles(
    rng: np.random.Generator, lo: float, hi: float, width: float, fixed: list[float]
) -> list[float]:
    """Centres of cross-aisles of `width` within [lo, hi]: the `fixed` ones and up to two
    more at random, each keeping a rack of at least `RACK_MIN` from its neighbours."""
    centres = list(fixed)
    if hi - lo <= width:
        return centres
    for _ in range(int(rng.integers(0 if fixed else 1, 3))):
        x = float(rng.uniform(lo + 0.5 * width, hi - 0.5 * width))
        if all(abs(x - c) >= width + RACK_MIN for c in centres):
            centres.append(x)
    return sorted(centres)


RACK_MIN = 1.0
"""Shortest rack [m] between two cross-aisles in an `aisles` map."""
TURN_EXTRA = 2.5
"""Most path length [m] an `aisles` map may add to the target so that the path can turn."""


def draw_aisles(
    n_agents: int, robot_radius: float, rng: np.random.Generator, name: str = "procedural_aisles"
) -> Scenario:
    """Rack rows parallel to the path, aisles between them, 1 to 3 cross-aisles.

    2 or 3 aisles of width `uniform(1, 1.4) * max(2, spawn_side / 2 + 1.2)` m between rack
    rows `uniform(0.4, 1.0)` m deep (rows also line the long walls), cut by cross-aisles
    about one aisle wide. The flock spawns in a staging area west of the racks; the path
    enters one aisle and, in 3 of 4 maps, turns through a cross-aisle into another (when the
    turn fits in at most `TURN_EXTRA` m more than the target length); the goal lies in the
    last aisle, whose racks run on past it to a 1-1.5 m side aisle along the east wall.
    """
    sizes = _Sizes(n_agents, robot_radius, rng)
    s, g = sizes.s, sizes.g
    aisles = int(rng.integers(2, 4))
    aisle = sizes.narrow * float(rng.uniform(1.0, 1.4))
    depth = float(rng.uniform(0.4, 1.0))
    height = aisles * aisle + (aisles + 1) * depth
    centres = depth + 0.5 * aisle + (aisle + depth) * np.arange(aisles)
    i = int(rng.integers(aisles))
    y0 = float(np.clip(centres[i], 0.5 * s + 0.5, height - 0.5 * s - 0.5))
    start = np.array([0.5 + 0.5 * s, y0])
    field_x0 = start[0] + 0.5 * s + float(rng.uniform(0.3, 0.8))
    entry = np.array([field_x0 - 0.3, centres[i]])
    cross = max(1.5, aisle * float(rng.uniform(0.8, 1.2)))
    ahead = sizes.length - float(np.linalg.norm(entry - start))  # path left after the entry
    turn_lo = field_x0 + RACK_MIN + 0.5 * cross  # leftmost cross-aisle centre
    j = i
    if rng.uniform() < 0.75:
        other = int(rng.choice([k for k in range(aisles) if k != i]))
        dy = abs(centres[other] - centres[i])
        # the shortest run east that fits the turn: a rack, the cross-aisle, a rack
        needed = turn_lo + 0.5 * cross + RACK_MIN - entry[0]
        if ahead - dy + TURN_EXTRA >= needed:
            j = other
            ahead = max(ahead, needed + dy)
    goal = np.array([entry[0] + ahead - abs(centres[j] - centres[i]), centres[j]])
    points = [start, entry]
    fixed = []
    if j != i:
        turn = float(rng.uniform(turn_lo, goal[0] - 0.5 * cross - RACK_MIN))
        points += [np.array([turn, centres[i]]), np.array([turn, centres[j]])]
        fixed = [turn]
    if np.allclose(points[0], points[1]):
        points = points[1:]
    radius = 0.5 * min(aisle, cross)
    # the rounded bends shorten the path: move the goal east by what they save
    corners = np.array([*points, goal])
    goal = goal + np.array([LineString(corners).length - _fillet(corners, radius).length, 0.0])
    path = _fillet(np.array([*points, goal]), radius)
    field_x1 = goal[0] + g + float(rng.uniform(0.5, 2.0))
    gaps = _cross_aisles(rng, field_x0 + RACK_MIN, field_x1 - RACK_MIN, cross, fixed)
    edges = [field_x0, *[x for c in gaps for x in (c - 0.5 * cross, c + 0.5 * cross)], field_x1]
    racks = [
        box(a, row * (aisle + depth), b, row * (aisle + depth) + depth)
        for row in range(aisles + 1)
        for a, b in zip(edges[::2], edges[1::2], strict=True)
        if b - a > 1e-6
    ]
    arena = box(0.0, 0.0, field_x1 + float(rng.uniform(1.0, 1.5)), height)
    spawn = box(*(start - 0.5 * s), *(start + 0.5 * s))
    return _scenario(name, arena, racks, path, spawn, g)


# ---------------------------------------------------------------------------- builders

DRAWERS: dict[str, Callable[[int, float, np.random.Generator, str], Scenario]] = {
    "corridor": draw_corridor,
    "zigzag": draw_zigzag,
    "doorways": draw_doorways,
    "field": draw_field,
    "aisles": draw_aisles,
}
"""`kind -> draw(n_agents, robot_radius, rng, name) -> Scenario`: one draw, not yet
validated for the population."""


def build_kind(kind: str, n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """The map of `kind` for `seed`, validated for `n_agents` robots of `robot_radius`.

    Draws from stream `1 + attempt` of `SeedSequence(seed)` until a draw passes its own
    checks and [`Scenario.validate`][flockzoo.geometry.Scenario.validate], at most
    [`MAX_DRAWS`][flockzoo.scenarios.procedural.MAX_DRAWS] times.

    Raises:
        ValueError: unknown `kind`, bad `seed`, or no valid draw in
            [`MAX_DRAWS`][flockzoo.scenarios.procedural.MAX_DRAWS] attempts (the message gives the
            last reason).
    """
    if kind not in DRAWERS:
        raise ValueError(f"unknown procedural kind {kind!r}; known: {list(KINDS)}")
    seed = _check_seed(seed)
    draw = DRAWERS[kind]
    name = f"procedural_{kind}_s{seed}"
    reason = ""
    for attempt in range(MAX_DRAWS):
        try:
            scenario = draw(n_agents, robot_radius, _rng(seed, 1 + attempt), name)
            scenario.validate(n_agents, robot_radius)
        except ValueError as exc:  # _Redraw, or the Scenario's own validation
            reason = str(exc)
            continue
        return scenario
    raise ValueError(
        f"procedural scenario {kind!r}: no valid map for seed {seed}, n_agents {n_agents}, "
        f"robot_radius {robot_radius} in {MAX_DRAWS} draws; last reason: {reason}"
    )


@register("procedural", seeded=True)
def build_procedural(n_agents: int, seed: int, robot_radius: float) -> Scenario:
    """A random map of a random kind ([`kind_of`][flockzoo.scenarios.procedural.kind_of]) drawn from
    `seed`; see the module."""
    return build_kind(kind_of(seed), n_agents, seed, robot_radius)


def _register_kind(kind: str) -> None:
    def builder(n_agents: int, seed: int, robot_radius: float) -> Scenario:
        return build_kind(kind, n_agents, seed, robot_radius)

    builder.__name__ = f"build_procedural_{kind}"
    builder.__doc__ = f"Only ``{kind}`` maps of the ``procedural`` family, drawn from ``seed``."
    register(f"procedural_{kind}", seeded=True)(builder)


for _kind in KINDS:
    _register_kind(_kind)
