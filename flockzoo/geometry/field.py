"""The navigation field of a map: D(x), the shortest-path distance to the goal, and its direction.

What it is. For a disc robot of radius r, the centre lives in the free space shrunk by r,
F_r = (W - O) ⊖ r. The field gives, at any point x,

* D(x) = the length of the shortest path inside F_r from x to the goal region (the disc of
  radius `goal_radius` around the goal), 0 inside the goal region;
* φ(x) = the direction of that shortest route, -∇D / |∇D|; inside the goal region it points to
  the goal centre.

It is the reference direction and the progress potential of flock_v1 (docs/environment.md):
unlike the tangent of the polyline path, it is defined everywhere, points round a corner from
the inside of a bend as well as from the outside, and D telescopes as a potential.

How it is built (`build_field`, cached). The bounding box of the arena, padded by one cell, is
rasterized at cell side h (default `DEFAULT_CELL`; coarsened so that the raster never exceeds
`MAX_CELLS` cells): a cell is free when its centre lies in F_r (`shapely.contains_xy`). The
signed distance to the goal circle, |x - g| - R, gives the zero level set; blocked cells are
masked and `skfmm.distance` (second-order fast marching) solves the eikonal equation |∇D| = 1
through the free cells only, so D is the geodesic distance on the raster. Then

* free cells unreached by the front (pockets enclosed by obstacles) get the finite value
  max(reached D) + their distance to the nearest reached free cell, and are flagged in
  `NavigationField.reachable`;
* blocked cells hold D of the nearest reachable free cell plus the distance to it
  (`scipy.ndimage.distance_transform_edt`), so bilinear interpolation next to a wall, where a
  robot's centre may sit when it touches the wall, stays continuous and sane;
* φ at a free cell is the negated, normalized finite-difference gradient of the signed D, per
  axis: the central difference where both neighbours are reachable free cells and the two
  one-sided differences agree in sign; the one-sided difference towards the lower neighbour on
  a ridge (where two routes round an obstacle meet: the central difference would cancel); the
  one-sided difference into the free neighbour next to a wall (a wall cell's extrapolated value
  would push φ off the wall); 0 at a minimum along the axis. A cell whose two components both
  vanish (the goal centre) points to the goal centre, and (1, 0) if it is the goal centre.
  Blocked and unreachable cells take φ of their nearest reachable free cell.

Querying it: `NavigationField.distance_at`, `direction_at` and `angle_at` take points of any
leading shape (..., 2) and interpolate bilinearly between cell centres (points outside the
raster are clamped to it); `NavigationField.arrays` gives the plain arrays for the compiled and
torch samplers of `flockzoo.sim.field`, which share the contract of `sample_arrays` here.

The slow reference (`exact_distance`) computes D exactly (up to the polygonization of F_r's
arcs) with a visibility graph and Dijkstra; the tests and `benchmarks/field_accuracy.py`
compare the two (docs/navigation-field.md gives the measured error and build time).
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.sparse.csgraph
import shapely
import skfmm
from shapely.geometry import LineString, MultiPolygon, Point, Polygon
from shapely.geometry.polygon import orient

if TYPE_CHECKING:
    from flockzoo.geometry.scenario import Scenario

DEFAULT_CELL = 0.05
"""Default raster cell side h [m]."""
MAX_CELLS = 4_000_000
"""Most raster cells; a finer requested cell is coarsened to fit (about 100 MB per field)."""
CACHE_SIZE = 64
"""Fields kept by `build_field`'s LRU cache (procedural maps change at every reset)."""
ZERO_NORM = 1e-9
"""Norm below which an interpolated direction counts as zero (see `sample_arrays`)."""
GOAL_ARC_VERTICES = 720
"""Vertices of the polygon standing for the goal circle in `exact_distance` (only to find where
the circle meets the walls: a 1.9e-5 * R error there)."""


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class NavigationField:
    """D and φ of one map on a raster of cell centres (see the module docstring).

    Attributes:
        origin: (x, y) [m] of the centre of cell [0, 0]; cell [j, i] is centred at
            (origin_x + i * cell, origin_y + j * cell) (row j along y, column i along x).
        cell: cell side h [m].
        distance: (H, W) float64, read-only: D at cell centres [m], >= 0, exactly 0 at free
            cells inside the goal region; blocked cells hold D of the nearest reachable free
            cell plus the distance to it; unreachable free cells hold max(reached D) + their
            distance to the nearest reached cell.
        direction: (H, W, 2) float64, read-only: unit vector of the shortest route (-∇D
            normalized); inside the goal region it points to the goal centre.
        free: (H, W) bool, read-only: the cell centre lies in the free space shrunk by the
            robot radius.
        goal: goal centre (x, y) [m].
        goal_radius: R [m] of the goal region.
        robot_radius: r [m] the free space was shrunk by.
        build_seconds: wall time `build_field` took to make it [s].
        reachable: (H, W) bool, read-only: a free cell the fast-marching front reached from
            the goal (free cells in an enclosed pocket are free but not reachable).
    """

    origin: tuple[float, float]
    cell: float
    distance: np.ndarray
    direction: np.ndarray
    free: np.ndarray
    goal: tuple[float, float]
    goal_radius: float
    robot_radius: float
    build_seconds: float
    reachable: np.ndarray
    _arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        h, w = self.distance.shape
        assert self.direction.shape == (h, w, 2), self.direction.shape
        assert self.free.shape == (h, w) and self.reachable.shape == (h, w)
        assert h >= 2 and w >= 2, "a field raster has at least 2 x 2 cells"
        for name in ("distance", "direction", "free", "reachable"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))
        params = np.array([self.origin[0], self.origin[1], self.cell, 0.0], dtype=np.float64)
        arrays = (
            self.distance,
            _readonly(self.direction[..., 0].astype(np.float64)),
            _readonly(self.direction[..., 1].astype(np.float64)),
            _readonly(params),
        )
        object.__setattr__(self, "_arrays", arrays)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W): raster rows (along y) and columns (along x)."""
        return self.distance.shape

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The field for compiled kernels: C-contiguous, read-only float64 arrays
        (distance (H, W), dir_x (H, W), dir_y (H, W), params (4,) = [origin_x, origin_y, cell,
        0]). The same objects at every call."""
        return self._arrays

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(D, ux, uy) at points (..., 2), each of shape (...): `sample_arrays` on this field."""
        return sample_arrays(*self._arrays, points)

    def distance_at(self, points: np.ndarray) -> np.ndarray:
        """D [m] at points (..., 2) -> (...), float64: bilinear between cell centres, points
        outside the raster clamped to it. Within one cell of the goal circle the interpolant
        blends cells inside (0) and outside, so it can be up to ~h above 0 just inside it."""
        return self.sample(points)[0]

    def direction_at(self, points: np.ndarray) -> np.ndarray:
        """Unit direction of the shortest route at points (..., 2) -> (..., 2), float64:
        bilinear interpolation of the components, renormalized; where the interpolated vector
        vanishes (a ridge between two routes) it is the direction of the nearest of the four
        cell centres (see `sample_arrays`)."""
        _, ux, uy = self.sample(points)
        return np.stack([ux, uy], axis=-1)

    def angle_at(self, points: np.ndarray) -> np.ndarray:
        """atan2 of `direction_at` [rad] in (-pi, pi], shape (...)."""
        _, ux, uy = self.sample(points)
        return np.arctan2(uy, ux)


def sample_arrays(
    distance: np.ndarray,
    dir_x: np.ndarray,
    dir_y: np.ndarray,
    params: np.ndarray,
    points: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference field sampler (numpy): (D, ux, uy) at points (..., 2), each (...).

    The contract every sampler (`flockzoo.sim.field`) follows: with fx = (x - origin_x) / cell
    clamped to [0, W - 1] and i0 = min(floor(fx), W - 2), tx = fx - i0 (the same along y), D and
    the two direction components are interpolated bilinearly from cells (j0, i0), (j0, i0 + 1),
    (j0 + 1, i0), (j0 + 1, i0 + 1); the direction is then renormalized, and where its norm is
    below `ZERO_NORM` it is the direction of the corner with the largest bilinear weight (the
    first of those four on a tie).
    """
    pts = np.asarray(points, dtype=np.float64)
    assert pts.shape[-1] == 2, f"points must have shape (..., 2), got {pts.shape}"
    h, w = distance.shape
    ox, oy, cell = float(params[0]), float(params[1]), float(params[2])
    fx = np.clip((pts[..., 0] - ox) / cell, 0.0, w - 1.0)
    fy = np.clip((pts[..., 1] - oy) / cell, 0.0, h - 1.0)
    i0 = np.minimum(np.floor(fx).astype(np.int64), w - 2)
    j0 = np.minimum(np.floor(fy).astype(np.int64), h - 2)
    tx = fx - i0
    ty = fy - j0
    weights = ((1 - ty) * (1 - tx), (1 - ty) * tx, ty * (1 - tx), ty * tx)
    corners = ((j0, i0), (j0, i0 + 1), (j0 + 1, i0), (j0 + 1, i0 + 1))

    def blend(a: np.ndarray) -> np.ndarray:
        return sum(wk * a[jk, ik] for wk, (jk, ik) in zip(weights, corners, strict=True))

    d = blend(distance)
    ux = blend(dir_x)
    uy = blend(dir_y)
    norm = np.hypot(ux, uy)
    small = norm < ZERO_NORM
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(small, 0.0, ux / norm)
        uy = np.where(small, 0.0, uy / norm)
    if np.any(small):
        best = np.argmax(np.stack(weights, axis=-1), axis=-1)  # first maximum on a tie
        jb = np.choose(best, [c[0] for c in corners])
        ib = np.choose(best, [c[1] for c in corners])
        ux = np.where(small, dir_x[jb, ib], ux)
        uy = np.where(small, dir_y[jb, ib], uy)
    return np.asarray(d, dtype=np.float64), ux, uy


# --------------------------------------------------------------------------------------------
# Building


def _check_radius(scenario: Scenario, robot_radius: float) -> float:
    r = float(robot_radius)
    if not math.isfinite(r) or r < 0:
        raise ValueError(
            f"scenario {scenario.name!r}: robot_radius must be finite and >= 0, "
            f"got {robot_radius!r}"
        )
    return r


def shrunk_free_space(scenario: Scenario, robot_radius: float) -> Polygon | MultiPolygon:
    """F_r: where the centre of a disc robot of radius r may be (round joins, shapely's default
    16 segments per quarter circle: vertices on the arcs, so the polygon exceeds the true set by
    at most r * (1 - cos(pi / 64)) = 1.2e-3 r)."""
    r = _check_radius(scenario, robot_radius)
    shrunk = scenario.free_space.buffer(-r) if r > 0 else scenario.free_space
    if shrunk.is_empty:
        raise ValueError(
            f"scenario {scenario.name!r}: no free space is left for a robot of radius {r} m"
        )
    return shrunk


def _goal_check(scenario: Scenario, shrunk: Any, r: float) -> None:
    if not shrunk.intersects(Point(scenario.goal).buffer(scenario.goal_radius)):
        raise ValueError(
            f"scenario {scenario.name!r}: the goal region (centre "
            f"({scenario.goal[0]:.3f}, {scenario.goal[1]:.3f}), radius {scenario.goal_radius} m) "
            f"does not meet the free space shrunk by the robot radius {r} m"
        )


def _axis_gradient(s: np.ndarray, ok: np.ndarray, h: float, axis: int) -> np.ndarray:
    """One component of ∇s at every cell (see the module docstring): central, one-sided
    towards the lower neighbour on a ridge, one-sided into the free neighbour at a wall, 0
    at a minimum along the axis or with no usable neighbour. `ok` marks usable cells."""
    sp = np.moveaxis(s, axis, 0)
    okp = np.moveaxis(ok, axis, 0)
    lo = np.full_like(sp, np.nan)
    hi = np.full_like(sp, np.nan)
    lo[1:] = np.where(okp[:-1], sp[:-1], np.nan)
    hi[:-1] = np.where(okp[1:], sp[1:], np.nan)
    back = (sp - lo) / h
    fwd = (hi - sp) / h
    has_lo = ~np.isnan(lo)
    has_hi = ~np.isnan(hi)
    both = has_lo & has_hi
    g = np.zeros_like(sp)
    with np.errstate(invalid="ignore"):
        monotone = both & (back * fwd > 0)
        g = np.where(monotone, 0.5 * (back + fwd), g)
        # not monotone: a ridge (a neighbour lower) takes the side of the lower neighbour,
        # a minimum (no neighbour lower) stays 0
        ridge = both & ~monotone & (np.fmin(lo, hi) < sp)
        g = np.where(ridge & (lo <= hi), back, g)
        g = np.where(ridge & (lo > hi), fwd, g)
    g = np.where(has_lo & ~has_hi, back, g)
    g = np.where(has_hi & ~has_lo, fwd, g)
    return np.moveaxis(np.nan_to_num(g), 0, axis)


def _raster(scenario: Scenario, cell: float) -> tuple[float, tuple[float, float], int, int]:
    minx, miny, maxx, maxy = scenario.bounds
    h = cell
    while True:
        w = math.ceil((maxx - minx) / h) + 2  # one padding cell each side
        hh = math.ceil((maxy - miny) / h) + 2
        if w * hh <= MAX_CELLS:
            break
        h *= math.sqrt(w * hh / MAX_CELLS) * 1.001
    origin = (minx - 0.5 * h, miny - 0.5 * h)
    return h, origin, hh, w


def _build(scenario: Scenario, r: float, cell: float) -> NavigationField:
    t0 = time.perf_counter()
    shrunk = shrunk_free_space(scenario, r)
    _goal_check(scenario, shrunk, r)
    h, (ox, oy), nh, nw = _raster(scenario, cell)
    xs = ox + h * np.arange(nw)
    ys = oy + h * np.arange(nh)
    gx, gy = np.meshgrid(xs, ys)  # (H, W)
    shapely.prepare(shrunk)
    free = np.asarray(shapely.contains_xy(shrunk, gx, gy), dtype=bool)
    goal = np.asarray(scenario.goal, dtype=np.float64)
    radius = float(scenario.goal_radius)
    signed = np.hypot(gx - goal[0], gy - goal[1]) - radius
    if not np.any(free & (signed <= 0)):
        raise ValueError(
            f"scenario {scenario.name!r}: no free cell centre of the {h:.4g} m raster lies in "
            "the goal region (the goal meets the shrunk free space only in a sliver): use a "
            "smaller cell"
        )
    try:
        solved = skfmm.distance(np.ma.MaskedArray(signed, ~free), dx=h, order=2)
    except ValueError as exc:  # no zero contour between unmasked neighbours
        raise ValueError(
            f"scenario {scenario.name!r}: fast marching found no goal boundary between free "
            f"cells of the {h:.4g} m raster ({exc}): use a smaller cell"
        ) from exc
    reach = free & ~np.ma.getmaskarray(solved)
    s = np.where(reach, np.ma.getdata(solved), 0.0)

    # spawn region: every free cell in it must be reachable from the goal
    sx0, sy0, sx1, sy1 = scenario.spawn_region.bounds
    win = (gx >= sx0) & (gx <= sx1) & (gy >= sy0) & (gy <= sy1) & free
    in_spawn = np.zeros_like(free)
    in_spawn[win] = shapely.contains_xy(scenario.spawn_region, gx[win], gy[win])
    if not np.any(in_spawn):
        c = scenario.spawn_region.centroid
        jc = int(np.clip(round((c.y - oy) / h), 0, nh - 1))
        ic = int(np.clip(round((c.x - ox) / h), 0, nw - 1))
        in_spawn[jc, ic] = True
        stuck = not reach[jc, ic]
    else:
        stuck = bool(np.any(in_spawn & ~reach))
    if stuck:
        raise ValueError(
            f"scenario {scenario.name!r}: part of the spawn region cannot reach the goal "
            f"region in the free space shrunk by the robot radius {r} m"
        )

    dist_to_reach, (nj, ni) = scipy.ndimage.distance_transform_edt(
        ~reach, sampling=h, return_indices=True
    )
    d_free = np.maximum(s, 0.0)
    d_max = float(d_free[reach].max())
    distance = np.where(reach, d_free, d_free[nj, ni] + dist_to_reach)
    pocket = free & ~reach
    distance = np.where(pocket, d_max + dist_to_reach, distance)

    gxd = _axis_gradient(s, reach, h, axis=1)
    gyd = _axis_gradient(s, reach, h, axis=0)
    norm = np.hypot(gxd, gyd)
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(norm > 0, -gxd / norm, 0.0)
        uy = np.where(norm > 0, -gyd / norm, 0.0)
    flat = reach & (norm == 0)
    if np.any(flat):  # the goal centre (no neighbour lower): point at it
        vx, vy = goal[0] - gx[flat], goal[1] - gy[flat]
        vn = np.hypot(vx, vy)
        ux[flat] = np.where(vn > 0, vx / np.where(vn > 0, vn, 1.0), 1.0)
        uy[flat] = np.where(vn > 0, vy / np.where(vn > 0, vn, 1.0), 0.0)
    ux = np.where(reach, ux, ux[nj, ni])
    uy = np.where(reach, uy, uy[nj, ni])

    return NavigationField(
        origin=(float(ox), float(oy)),
        cell=float(h),
        distance=distance.astype(np.float64),
        direction=np.stack([ux, uy], axis=-1),
        free=free,
        goal=(float(goal[0]), float(goal[1])),
        goal_radius=radius,
        robot_radius=r,
        build_seconds=time.perf_counter() - t0,
        reachable=reach,
    )


_CACHE: OrderedDict[tuple, NavigationField] = OrderedDict()
_CACHE_LOCK = threading.Lock()


def build_field(
    scenario: Scenario, robot_radius: float, cell: float | None = None
) -> NavigationField:
    """The navigation field of `scenario` for robots of radius `robot_radius` [m].

    Cached: the same geometry (wall segments, spawn region, goal, goal radius, robot radius,
    requested cell) gives the same object, from an LRU cache of `CACHE_SIZE` fields
    (thread-safe; two threads missing at once may both build, one result is kept).

    Args:
        scenario: the map.
        robot_radius: r [m] >= 0; the free space is shrunk by it.
        cell: raster cell side [m], `DEFAULT_CELL` when None; coarsened so that the raster
            has at most `MAX_CELLS` cells (`NavigationField.cell` gives the one used).

    Raises:
        ValueError (naming the scenario): a bad radius or cell; no free space left; the goal
            region does not meet the shrunk free space (or only in a sliver thinner than a
            cell); part of the spawn region cannot reach the goal.
    """
    r = _check_radius(scenario, robot_radius)
    h = DEFAULT_CELL if cell is None else float(cell)
    if not math.isfinite(h) or h <= 0:
        raise ValueError(f"scenario {scenario.name!r}: cell must be finite and > 0, got {cell!r}")
    key = (
        scenario.wall_segments().tobytes(),
        shapely.to_wkb(scenario.spawn_region),
        np.asarray(scenario.goal, dtype=np.float64).tobytes(),
        float(scenario.goal_radius),
        r,
        h,
    )
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    built = _build(scenario, r, h)
    with _CACHE_LOCK:
        kept = _CACHE.setdefault(key, built)
        _CACHE.move_to_end(key)
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return kept


def clear_cache() -> None:
    """Forget every cached field (for tests and benchmarks of the build time)."""
    with _CACHE_LOCK:
        _CACHE.clear()


# --------------------------------------------------------------------------------------------
# The exact reference


def _reflex_vertices(shrunk: Any) -> np.ndarray:
    """(N, 3, 2): each reflex vertex of F_r's rings with its two ring neighbours, rows
    [vertex, previous, next]. Shortest paths bend only at reflex vertices."""
    out = []
    polys = list(shrunk.geoms) if isinstance(shrunk, MultiPolygon) else [shrunk]
    for poly in polys:
        poly = orient(poly, sign=1.0)  # exterior CCW, holes CW: the interior on the left
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords, dtype=np.float64)[:-1, :2]
            if len(c) < 3:
                continue
            prev = np.roll(c, 1, axis=0)
            nxt = np.roll(c, -1, axis=0)
            e1 = c - prev
            e2 = nxt - c
            cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
            keep = cross < 0  # a right turn with the interior on the left: reflex
            out.append(np.stack([c[keep], prev[keep], nxt[keep]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 3, 2))


def _goal_arc_ends(shrunk: Any, goal: np.ndarray, radius: float) -> np.ndarray:
    """(K, 2): where the goal circle crosses F_r's boundary (ends of its free arcs)."""
    t = np.linspace(0.0, 2 * np.pi, GOAL_ARC_VERTICES + 1)
    circle = LineString(np.stack([goal[0] + radius * np.cos(t), goal[1] + radius * np.sin(t)], 1))
    hit = circle.intersection(shrunk.boundary)
    pts = shapely.get_coordinates(hit)
    return pts[:, :2] if len(pts) else np.zeros((0, 2))


def _covered(shrunk: Any, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) bool: segment a[k] -> b[k] lies in F_r (boundary included)."""
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    return shapely.covers(shrunk, lines)


def _direct(shrunk: Any, x: np.ndarray, goal: np.ndarray, radius: float) -> np.ndarray:
    """(m,): |x - g| - R where the straight segment to the nearest goal point lies in F_r
    (0 inside the goal), inf elsewhere."""
    v = x - goal
    d = np.hypot(v[:, 0], v[:, 1])
    inside = d <= radius
    with np.errstate(invalid="ignore", divide="ignore"):
        foot = goal + v * (radius / np.where(d > 0, d, 1.0))[:, None]
    out = np.full(len(x), np.inf)
    out[inside] = 0.0
    rest = np.flatnonzero(~inside)
    ok = _covered(shrunk, x[rest], foot[rest])
    out[rest[ok]] = d[rest[ok]] - radius
    return out


def _tangent_at(u: np.ndarray, prev: np.ndarray, nxt: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(m,) bool: the line u -> v leaves both ring neighbours of u on one side (a shortest path
    through u towards v can bend there)."""
    d = v - u
    c1 = d[:, 0] * (prev[:, 1] - u[:, 1]) - d[:, 1] * (prev[:, 0] - u[:, 0])
    c2 = d[:, 0] * (nxt[:, 1] - u[:, 1]) - d[:, 1] * (nxt[:, 0] - u[:, 0])
    scale = np.hypot(d[:, 0], d[:, 1]) * 1e-9
    return c1 * c2 >= -scale * scale


@dataclass(frozen=True)
class _Graph:
    shrunk: Any
    nodes: np.ndarray  # (N, 2)
    dist: np.ndarray  # (N,) exact D at the nodes
    goal: np.ndarray
    radius: float


def _graph(scenario: Scenario, robot_radius: float) -> _Graph:
    shrunk = shrunk_free_space(scenario, robot_radius)
    _goal_check(scenario, shrunk, float(robot_radius))
    shapely.prepare(shrunk)
    goal = np.asarray(scenario.goal, dtype=np.float64)
    radius = float(scenario.goal_radius)
    reflex = _reflex_vertices(shrunk)
    ends = _goal_arc_ends(shrunk, goal, radius)
    nv = len(reflex)
    nodes = np.concatenate([reflex[:, 0], ends]) if nv else ends
    n = len(nodes)
    # candidate edges: reflex-reflex pairs tangent at both ends, reflex-end pairs tangent at the
    # reflex end (a goal arc end is where a path stops)
    ii, jj = np.triu_indices(n, k=1)
    keep = np.ones(len(ii), dtype=bool)
    for end, other in ((ii, jj), (jj, ii)):
        is_reflex = end < nv
        idx = np.flatnonzero(is_reflex & keep)
        e = end[idx]
        keep[idx] = _tangent_at(reflex[e, 0], reflex[e, 1], reflex[e, 2], nodes[other[idx]])
    keep &= ~((ii >= nv) & (jj >= nv))  # end to end: both are at D = 0 already
    ii, jj = ii[keep], jj[keep]
    vis = _covered(shrunk, nodes[ii], nodes[jj])
    ii, jj = ii[vis], jj[vis]
    w = np.hypot(*(nodes[ii] - nodes[jj]).T)
    # a source node s = n: to each node at its direct distance, to each arc end at ~0
    direct = _direct(shrunk, nodes, goal, radius)
    direct[nv:] = 0.0
    src = np.flatnonzero(np.isfinite(direct))
    rows = np.concatenate([ii, jj, np.full(len(src), n)])
    cols = np.concatenate([jj, ii, src])
    wts = np.concatenate([w, w, np.maximum(direct[src], 1e-300)])
    g = scipy.sparse.csr_matrix((wts, (rows, cols)), shape=(n + 1, n + 1))
    dist = scipy.sparse.csgraph.dijkstra(g, directed=True, indices=n)[:n]
    return _Graph(shrunk, nodes, dist, goal, radius)


def exact_distance(scenario: Scenario, robot_radius: float, points: np.ndarray) -> np.ndarray:
    """The slow reference D [m] at points (m, 2) -> (m,): the exact shortest path in F_r to the
    goal region, inf for points outside F_r or unable to reach it.

    A visibility graph: the nodes are F_r's reflex vertices (where shortest paths bend) and the
    points where the goal circle crosses F_r's boundary; an edge joins two nodes whose segment
    lies in F_r and is tangent to the boundary at each reflex end (`shapely.covers`, vectorized);
    each node starts at its straight distance to the goal disc where the segment to the
    nearest goal point lies in F_r. Dijkstra (`scipy.sparse.csgraph`) gives D at the nodes, and
    at a query point D = min(direct distance, min over visible nodes v of |x - v| + D(v)),
    visiting nodes in increasing order of that sum and stopping at the first visible one.

    Exact up to F_r's polygonization (vertices on the arcs; see `shrunk_free_space`): a path
    that wraps round a rounded corner is shorter by at most r * θ * (1 - sinc(pi / 64)), below
    0.1 mm per corner for r = 0.105 m. Built afresh at every call: ask for many points at once.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    gr = _graph(scenario, robot_radius)
    inside = shapely.intersects_xy(gr.shrunk, pts[:, 0], pts[:, 1])
    out = np.full(len(pts), np.inf)
    idx = np.flatnonzero(inside)
    out[idx] = _direct(gr.shrunk, pts[idx], gr.goal, gr.radius)
    finite = np.isfinite(gr.dist)
    nodes, nd = gr.nodes[finite], gr.dist[finite]
    batch = 16
    for k in idx:
        p = pts[k]
        total = np.hypot(*(nodes - p).T) + nd
        order = np.argsort(total)
        order = order[total[order] < out[k]]
        for start in range(0, len(order), batch):
            cand = order[start : start + batch]
            ok = _covered(gr.shrunk, np.broadcast_to(p, (len(cand), 2)), nodes[cand])
            if ok.any():
                out[k] = min(out[k], float(total[cand[np.argmax(ok)]]))
                break
    return out
