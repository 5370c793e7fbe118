"""The `Scenario`: arena W, obstacles O, navigation path, spawn and goal regions.

Why validate here, once, when the scenario is built: a path that clips an obstacle or a spawn
region that cannot hold the population would otherwise surface hundreds of steps into an
episode as robots stuck at reset, a goal nobody can reach or a silent overlap. Every check
raises `ValueError` with the scenario's name, what is wrong and, where possible, where.

Two levels of checks:

* construction (`__post_init__`) checks what does not depend on the robots: valid, non-empty
  arena; every obstacle valid and inside the arena; the path has >= 2 points and lies in free
  space; the spawn region lies in free space; the goal region meets free space.
* [`Scenario.validate`][flockzoo.geometry.Scenario.validate] adds what depends on the population and
  the robot size: the path keeps `robot_radius` away from every wall and obstacle, and the spawn
  grid (`flockzoo.geometry.packing`) holds `n_agents` robots.

Derived arrays (`wall_segments`, `path_points`, spawn-grid cells) are computed once and
cached on the instance as read-only arrays, so the simulation can call them freely.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, TypeGuard

import numpy as np
import shapely
import shapely.errors
from shapely.geometry import LineString, MultiPolygon, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from flockzoo.geometry.packing import DEFAULT_CLEARANCE, DEFAULT_JITTER, grid_cells
from flockzoo.geometry.segments import polygon_segments

DEFAULT_ROBOT_RADIUS = 0.105
"""TurtleBot3 Burger body radius [m]; equals `FlockConfig().robot_radius`. Used only to
compute `Scenario.max_agents` when it is not given."""

_AREA_TOL = 1e-9
"""Relative area [m^2 per m^2] below which a difference of polygons counts as round-off."""

RESOLUTION_FRACTION = 0.01
"""Coarsest allowed position resolution, as a fraction of one step (`max_linear_speed * dt`):
the simulation's float spacing at the scenario's farthest coordinate from the origin must be at
most this (see [`Scenario.check_resolution`][flockzoo.geometry.Scenario.check_resolution]). In
float32 and with the TurtleBot3 defaults (a 0.022 m step) that allows coordinates below 2048 m in
magnitude."""


def check_geometry(geometry: Any, what: str, validity: bool = True) -> None:
    """Refuse non-finite coordinates and invalid polygons, naming `what` and the problem.

    Run before any shapely set operation: GEOS raises its own, unhelpful exceptions (or
    silently gives nonsense) on NaN coordinates and self-intersecting rings. `validity=False`
    checks the coordinates only.

    Raises:
        ValueError: a NaN or infinite coordinate; an invalid (e.g. self-intersecting) polygon.
    """
    coords = shapely.get_coordinates(geometry)
    bad = ~np.isfinite(coords).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{what} has a non-finite coordinate (NaN or inf): vertex {int(np.argmax(bad))} is "
            f"{tuple(coords[bad][0].tolist())}"
        )
    if validity and isinstance(geometry, Polygon | MultiPolygon) and not geometry.is_valid:
        raise ValueError(
            f"{what} is invalid: {shapely.is_valid_reason(geometry)} (a polygon's rings must "
            "not cross themselves or each other; shapely.make_valid can repair it)"
        )


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _is_count(value: object) -> TypeGuard[numbers.Integral]:
    """True for an integer >= 1 (numpy integers included, bools excluded)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and int(value) >= 1


def _fmt_xy(point: Point | tuple[float, float] | np.ndarray) -> str:
    x, y = (point.x, point.y) if isinstance(point, Point) else point
    return f"({x:.3f}, {y:.3f})"


@dataclass(frozen=True)
class Scenario:
    """A validated 2-D world: arena, obstacles, navigation path, spawn and goal regions.

    Units are metres. Build one directly from shapely objects, with
    [`flockzoo.scenarios.make`][flockzoo.scenarios.make] from a registered name, or from a
    GeoJSON/WKT file.

    Attributes:
        name: identifier used in error messages, logs and renders.
        arena: the world W; robots never leave it. May have holes (interior walls).
        obstacles: polygons O inside the arena; robots cannot enter them.
        path: navigation path through free space, from start to goal. Its tangent is the
            reference direction of the alignment reward; its end is the goal.
        spawn_region: where robots are placed at reset; must lie in free space.
        goal_radius: the goal region is the disc of this radius around the path's end.
        max_agents: the largest population the spawn region holds. When `None` it is
            computed for robots of radius `DEFAULT_ROBOT_RADIUS` with the default spawn
            clearance; when given, it is also an upper limit that
            [`validate`][flockzoo.geometry.Scenario.validate] enforces.
    """

    name: str
    arena: Polygon
    obstacles: tuple[Polygon, ...]
    path: LineString
    spawn_region: Polygon
    goal_radius: float
    max_agents: int | None = None
    _cache: dict[Any, Any] = field(
        default_factory=dict, init=False, repr=False, compare=False, hash=False
    )

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Scenario name must be a non-empty string, got {self.name!r}")
        if isinstance(self.obstacles, Polygon) or not hasattr(self.obstacles, "__iter__"):
            raise ValueError(
                f"scenario {self.name!r}: obstacles must be a sequence of Polygons, "
                f"got {type(self.obstacles).__name__}"
            )
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        try:
            self._check_all()
        except shapely.errors.ShapelyError as exc:  # a safety net: GEOS failing on odd input
            raise ValueError(f"scenario {self.name!r}: geometry operation failed: {exc}") from exc

    def _check_all(self) -> None:
        for what, geometry in (
            ("arena", self.arena),
            *((f"obstacle {i}", o) for i, o in enumerate(self.obstacles)),
            ("path", self.path),
            ("spawn_region", self.spawn_region),
        ):
            if isinstance(geometry, shapely.Geometry):  # validity: the _check_* below
                check_geometry(geometry, f"scenario {self.name!r}: {what}", validity=False)
        self._check_arena()
        self._check_obstacles()
        free = self.arena.difference(unary_union(self.obstacles)) if self.obstacles else self.arena
        if free.is_empty or free.area <= 0.0:
            raise ValueError(f"scenario {self.name!r}: obstacles cover the whole arena")
        self._cache["free_space"] = free
        self._check_path(free)
        self._check_spawn(free)
        self._check_goal(free)
        declared = self.max_agents is not None
        self._cache["max_agents_declared"] = declared
        if declared:
            if not _is_count(self.max_agents):
                raise ValueError(
                    f"scenario {self.name!r}: max_agents must be an int >= 1 or None, "
                    f"got {self.max_agents!r}"
                )
            object.__setattr__(self, "max_agents", int(self.max_agents))
        else:
            object.__setattr__(self, "max_agents", len(self.spawn_cells(DEFAULT_ROBOT_RADIUS)))

    # ---------------------------------------------------------------- construction checks

    def _check_arena(self) -> None:
        arena = self.arena
        if not isinstance(arena, Polygon):
            raise ValueError(
                f"scenario {self.name!r}: arena must be a shapely Polygon, "
                f"got {type(arena).__name__}"
            )
        if arena.is_empty:
            raise ValueError(f"scenario {self.name!r}: arena is empty")
        if not arena.is_valid:
            raise ValueError(
                f"scenario {self.name!r}: arena polygon is invalid: "
                f"{shapely.is_valid_reason(arena)}"
            )
        if arena.area <= 0.0:
            raise ValueError(f"scenario {self.name!r}: arena is empty (zero area)")

    def _check_obstacles(self) -> None:
        for i, obstacle in enumerate(self.obstacles):
            if not isinstance(obstacle, Polygon):
                raise ValueError(
                    f"scenario {self.name!r}: obstacle {i} must be a shapely Polygon, got "
                    f"{type(obstacle).__name__} (split a MultiPolygon with list(multi.geoms))"
                )
            if not obstacle.is_empty and not obstacle.is_valid:
                raise ValueError(
                    f"scenario {self.name!r}: obstacle {i} is invalid: "
                    f"{shapely.is_valid_reason(obstacle)}"
                )
            if obstacle.is_empty or obstacle.area <= 0.0:
                raise ValueError(f"scenario {self.name!r}: obstacle {i} is empty (zero area)")
            outside = obstacle.difference(self.arena).area
            if outside > _AREA_TOL * max(1.0, obstacle.area):
                where = (
                    "lies entirely outside the arena"
                    if outside >= obstacle.area * (1 - 1e-9)
                    else f"extends {outside:.4g} m^2 outside the arena"
                )
                raise ValueError(
                    f"scenario {self.name!r}: obstacle {i} {where}; clip it with "
                    "obstacle.intersection(arena) or enlarge the arena"
                )

    def _check_path(self, free: BaseGeometry) -> None:
        path = self.path
        if not isinstance(path, LineString):
            raise ValueError(
                f"scenario {self.name!r}: path must be a shapely LineString, "
                f"got {type(path).__name__}"
            )
        coords = np.asarray(path.coords, dtype=np.float64)
        if len(coords) < 2 or path.length <= 0.0:
            raise ValueError(
                f"scenario {self.name!r}: path needs at least 2 distinct points, got {len(coords)}"
            )
        if not np.all(np.isfinite(coords)):
            raise ValueError(f"scenario {self.name!r}: path has non-finite coordinates")
        outside = path.difference(free)
        if not outside.is_empty and outside.length > 1e-9:
            raise ValueError(
                f"scenario {self.name!r}: path leaves free space for {outside.length:.3f} m, "
                f"e.g. at {_fmt_xy(outside.representative_point())} (it crosses an obstacle "
                "or the arena wall)"
            )

    def _check_spawn(self, free: BaseGeometry) -> None:
        spawn = self.spawn_region
        if not isinstance(spawn, Polygon):
            raise ValueError(
                f"scenario {self.name!r}: spawn_region must be a shapely Polygon, "
                f"got {type(spawn).__name__}"
            )
        if not spawn.is_empty and not spawn.is_valid:
            raise ValueError(
                f"scenario {self.name!r}: spawn_region is invalid: {shapely.is_valid_reason(spawn)}"
            )
        if spawn.is_empty or spawn.area <= 0.0:
            raise ValueError(f"scenario {self.name!r}: spawn_region is empty (zero area)")
        outside = spawn.difference(free)
        if outside.area > _AREA_TOL * max(1.0, spawn.area):
            raise ValueError(
                f"scenario {self.name!r}: spawn_region is not inside free space: "
                f"{outside.area:.4g} m^2 of it lies in an obstacle or outside the arena, "
                f"e.g. at {_fmt_xy(outside.representative_point())}"
            )

    def _check_goal(self, free: BaseGeometry) -> None:
        radius = self.goal_radius
        if (
            not isinstance(radius, numbers.Real)
            or isinstance(radius, bool)
            or not math.isfinite(radius)
            or radius <= 0.0
        ):
            raise ValueError(
                f"scenario {self.name!r}: goal_radius must be a finite number > 0, got {radius!r}"
            )
        object.__setattr__(self, "goal_radius", float(radius))
        if self.goal_region.intersection(free).area <= 0.0:
            raise ValueError(
                f"scenario {self.name!r}: goal region (radius {radius} m around "
                f"{_fmt_xy(self.goal)}) does not intersect free space"
            )

    # ---------------------------------------------------------------------- derived views

    @property
    def free_space(self) -> Polygon | MultiPolygon:
        """E = W - union(O): where robot centres may be (before accounting for their radius)."""
        return self._cache["free_space"]

    @property
    def goal(self) -> np.ndarray:
        """Goal point: the path's last vertex, float64 shape (2,) (a fresh copy)."""
        return np.array(self.path.coords[-1][:2], dtype=np.float64)

    @property
    def start(self) -> np.ndarray:
        """The path's first vertex, float64 shape (2,) (a fresh copy)."""
        return np.array(self.path.coords[0][:2], dtype=np.float64)

    @property
    def goal_region(self) -> Polygon:
        """Disc of radius `goal_radius` around [`goal`][flockzoo.geometry.Scenario.goal]; the flock
        centroid ends here."""
        if "goal_region" not in self._cache:
            self._cache["goal_region"] = Point(self.goal).buffer(self.goal_radius)
        return self._cache["goal_region"]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Arena bounding box `(minx, miny, maxx, maxy)`."""
        return tuple(float(v) for v in self.arena.bounds)  # type: ignore[return-value]

    def wall_segments(self) -> np.ndarray:
        """Every edge of the arena (exterior and holes) and of every obstacle ring.

        Computed once and cached. Read-only; copy it before modifying.

        Returns:
            float64 array of shape (S, 4), rows `[x0, y0, x1, y1]`: arena exterior first,
            then arena holes, then each obstacle's exterior and holes in order.
        """
        if "wall_segments" not in self._cache:
            segs = polygon_segments((self.arena, *self.obstacles))
            self._cache["wall_segments"] = _readonly(segs)
        return self._cache["wall_segments"]

    def path_points(self) -> np.ndarray:
        """Path vertices, start to goal: read-only float64 array of shape (P, 2), P >= 2."""
        if "path_points" not in self._cache:
            pts = np.ascontiguousarray(np.asarray(self.path.coords, dtype=np.float64)[:, :2])
            self._cache["path_points"] = _readonly(pts)
        return self._cache["path_points"]

    def spawn_area(self) -> Polygon | MultiPolygon:
        """`spawn_region` intersected with free space: where spawned bodies must lie."""
        if "spawn_area" not in self._cache:
            self._cache["spawn_area"] = self.spawn_region.intersection(self.free_space)
        return self._cache["spawn_area"]

    def spawn_cells(
        self,
        robot_radius: float,
        clearance: float = DEFAULT_CLEARANCE,
        jitter: float = DEFAULT_JITTER,
    ) -> np.ndarray:
        """Spawn-grid cell centres for this robot size, cached per (radius, clearance, jitter).

        See `flockzoo.geometry.packing`. Their count is the spawn capacity.

        Returns:
            read-only float64 array of shape (C, 2).
        """
        key = ("spawn_cells", float(robot_radius), float(clearance), float(jitter))
        if key not in self._cache:
            cells = grid_cells(self.spawn_area(), robot_radius, clearance, jitter)
            self._cache[key] = _readonly(cells)
        return self._cache[key]

    # ------------------------------------------------------------------------- validation

    def check_resolution(
        self, step_length: float, eps: float = float(np.finfo(np.float32).eps)
    ) -> None:
        """Refuse a scenario so far from the origin that positions cannot resolve one step.

        Positions are simulated in the file's own frame, in float32 by default. Far from the
        origin float spacing grows (0.06 m at 1e6 m): robots stop moving or every step
        looks like a contact. This refuses the scenario when the spacing at its farthest
        coordinate (`eps * 2**floor(log2(max|coordinate|))`) exceeds
        [`RESOLUTION_FRACTION`][flockzoo.geometry.RESOLUTION_FRACTION] of `step_length`
        (`max_linear_speed * dt`).

        Args:
            step_length: the longest distance [m] a robot moves in one step.
            eps: machine epsilon of the simulation's dtype (`torch.finfo(dtype).eps`).

        Raises:
            ValueError: the coordinates are too far from the origin; the message says how far
                is allowed.
        """
        far = max(abs(v) for v in self.bounds)
        allowed = RESOLUTION_FRACTION * step_length
        # the spacing of binary floats in [2^k, 2^(k+1)) is eps * 2^k
        spacing = eps * 2.0 ** math.floor(math.log2(far)) if far > 0 else 0.0
        if spacing > allowed:
            limit = 2.0 ** (math.floor(math.log2(allowed / eps)) + 1)
            raise ValueError(
                f"scenario {self.name!r}: coordinates reach {far:.4g} m from the origin, where "
                f"positions are spaced {spacing:.3g} m apart, more than "
                f"{RESOLUTION_FRACTION:.0%} of one step ({step_length:.4g} m = "
                f"max_linear_speed * dt); keep every coordinate below {limit:g} m in magnitude "
                "(translate the map, e.g. with shapely.affinity.translate) or simulate in "
                "float64 (dtype=torch.float64)"
            )

    def validate(
        self, n_agents: int, robot_radius: float, clearance: float = DEFAULT_CLEARANCE
    ) -> None:
        """Check that `n_agents` robots of radius `robot_radius` can run this scenario.

        Raises:
            ValueError: `n_agents` < 1 or not an int; `robot_radius` not > 0; the path
                passes closer than `robot_radius` to a wall or obstacle (a robot following
                it would collide); the spawn region holds fewer than `n_agents` robots;
                `n_agents` exceeds a declared `max_agents`.
        """
        if not _is_count(n_agents):
            raise ValueError(
                f"scenario {self.name!r}: n_agents must be an int >= 1, got {n_agents!r}"
            )
        if (
            not isinstance(robot_radius, numbers.Real)
            or not math.isfinite(robot_radius)
            or robot_radius <= 0.0
        ):
            raise ValueError(
                f"scenario {self.name!r}: robot_radius must be a finite number > 0, "
                f"got {robot_radius!r}"
            )
        walls = self.free_space.boundary
        gap = self.path.distance(walls)
        if gap < robot_radius - 1e-9:
            near = shapely.shortest_line(self.path, walls).coords[0]
            raise ValueError(
                f"scenario {self.name!r}: path passes {gap:.3f} m from a wall or obstacle near "
                f"{_fmt_xy(near)}; robots of radius {robot_radius} m need at least that much "
                "clearance along the path"
            )
        capacity = len(self.spawn_cells(robot_radius, clearance))
        if n_agents > capacity:
            raise ValueError(
                f"scenario {self.name!r}: spawn region holds at most {capacity} robots of "
                f"radius {robot_radius} m (capacity {capacity}, clearance {clearance} m), "
                f"asked for {n_agents}; enlarge spawn_region or use fewer robots"
            )
        if self._cache["max_agents_declared"] and n_agents > self.max_agents:
            raise ValueError(
                f"scenario {self.name!r}: declares max_agents={self.max_agents}, "
                f"asked for {n_agents}"
            )

    def summary(self) -> dict[str, float | int | str]:
        """Sizes for docs and logs: arena extent and area, path length, goal radius, capacity."""
        minx, miny, maxx, maxy = self.bounds
        return {
            "name": self.name,
            "arena_width": maxx - minx,
            "arena_height": maxy - miny,
            "free_area": float(self.free_space.area),
            "obstacles": len(self.obstacles),
            "path_length": float(self.path.length),
            "goal_radius": self.goal_radius,
            "spawn_capacity": len(self.spawn_cells(DEFAULT_ROBOT_RADIUS)),
        }
