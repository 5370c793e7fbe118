"""Where n non-overlapping robots fit inside a region: the spawn grid.

Why a jittered grid and not rejection sampling: rejection sampling of discs slows down sharply
as the region fills and can fail at random for a population the region can in fact hold, so
`reset()` would become slow or flaky at n = 100. A grid gives an exact, seed-independent
capacity (`len(grid_cells(...))`) that validation can quote, and choosing cells at random
and jittering each robot inside its own cell keeps resets varied while overlap is impossible
by construction.

Geometry of one cell (pitch p, robot radius r, clearance c, jitter j):

```text
p = 2 (r + c + j)
```

Each robot is placed at its cell centre plus an offset drawn uniformly from the disc of
radius j. Two robots in neighbouring cells are then at least `p - 2 j = 2 (r + c)` apart,
so their bodies are separated by at least 2c. A cell is kept only if every point of its
jitter disc is at least `r + c` from the region's boundary, i.e. its centre is at least
`r + c + j` inside, which is checked exactly with a point-to-boundary distance (a negative
`buffer` would approximate the rounded corners by chords and could admit a centre a fraction
of a millimetre too close).

Only numpy and shapely: this module is part of the geometry layer.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

DEFAULT_CLEARANCE = 0.05
"""Gap [m] kept between a spawned robot's body and the region boundary (and half the minimum
gap between two spawned bodies)."""

DEFAULT_JITTER = 0.05
"""Radius [m] of the random offset of a spawned robot around its grid-cell centre."""


MAX_GRID_CELLS = 2**21
"""Most spawn-grid cells a region's bounding box may span (about 2.1 million: a 590 m square at
the TurtleBot3 pitch of 0.41 m, far more than any population needs). The grid is built and
tested cell by cell, so its memory and time grow with the area; a larger region is refused
before it is built rather than taking gigabytes."""


def spawn_pitch(
    robot_radius: float, clearance: float = DEFAULT_CLEARANCE, jitter: float = DEFAULT_JITTER
) -> float:
    """Distance [m] between neighbouring spawn-grid cell centres: `2 (r + clearance + jitter)`.

    With the defaults and the TurtleBot3 radius 0.105 m this is 0.41 m.
    """
    _check_packing_args(robot_radius, clearance, jitter)
    return 2.0 * (robot_radius + clearance + jitter)


def grid_cells(
    region: Polygon | MultiPolygon,
    robot_radius: float,
    clearance: float = DEFAULT_CLEARANCE,
    jitter: float = DEFAULT_JITTER,
) -> np.ndarray:
    """Centres of the spawn-grid cells that fit entirely inside `region`.

    The square grid has pitch [`spawn_pitch`][flockzoo.geometry.spawn_pitch] and is centred on the
    region's bounding box (so a rectangle wastes the same margin on both sides). A cell is kept when
    its centre lies in `region` at distance >= `robot_radius + clearance + jitter` from the
    boundary.

    Returns:
        float64 array of shape (C, 2), row-major order (y, then x ascending); C may be 0.
    """
    _check_packing_args(robot_radius, clearance, jitter)
    if region.is_empty:
        return np.empty((0, 2), dtype=np.float64)
    pitch = 2.0 * (robot_radius + clearance + jitter)
    margin = robot_radius + clearance + jitter
    minx, miny, maxx, maxy = region.bounds
    axes = []
    for lo, hi in ((minx, maxx), (miny, maxy)):
        usable = (hi - lo) - 2.0 * margin
        if usable < 0.0:
            return np.empty((0, 2), dtype=np.float64)
        count = math.floor(usable / pitch + 1e-9) + 1
        centre = 0.5 * (lo + hi)
        axes.append(centre + (np.arange(count) - 0.5 * (count - 1)) * pitch)
    cells = len(axes[0]) * len(axes[1])
    if cells > MAX_GRID_CELLS:
        raise ValueError(
            f"spawn region of {maxx - minx:.0f} m x {maxy - miny:.0f} m spans {cells} spawn-grid "
            f"cells of pitch {pitch:g} m, more than the {MAX_GRID_CELLS} (MAX_GRID_CELLS) "
            "checked; give a smaller 'spawn' region (the robots need only a few square metres "
            "each)"
        )
    gx, gy = np.meshgrid(axes[0], axes[1])
    xy = np.column_stack([gx.ravel(), gy.ravel()])  # (G, 2)
    shapely.prepare(region)
    inside = shapely.contains_xy(region, xy[:, 0], xy[:, 1])
    xy = xy[inside]
    if len(xy):
        distance = shapely.distance(shapely.points(xy), region.boundary)  # (C,)
        xy = xy[distance >= margin - 1e-12]
    return np.ascontiguousarray(xy, dtype=np.float64)


def _check_packing_args(robot_radius: float, clearance: float, jitter: float) -> None:
    if not (math.isfinite(robot_radius) and robot_radius > 0.0):
        raise ValueError(f"robot_radius must be a finite number > 0, got {robot_radius!r}")
    if not (math.isfinite(clearance) and clearance >= 0.0):
        raise ValueError(f"clearance must be a finite number >= 0, got {clearance!r}")
    if not (math.isfinite(jitter) and jitter >= 0.0):
        raise ValueError(f"jitter must be a finite number >= 0, got {jitter!r}")
