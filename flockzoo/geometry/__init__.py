"""Scenario geometry: shapely arena, obstacles and path; validation; segment arrays.

This is the bottom layer of flockzoo (numpy + shapely only, no RL imports). Shapely is used
to build and validate a [`Scenario`][flockzoo.geometry.Scenario] once; the simulation then works on
the plain arrays it exposes (`wall_segments()`, `path_points()`, spawn-grid cells).
"""

from flockzoo.geometry.packing import (
    DEFAULT_CLEARANCE,
    DEFAULT_JITTER,
    grid_cells,
    spawn_pitch,
)
from flockzoo.geometry.scenario import (
    DEFAULT_ROBOT_RADIUS,
    RESOLUTION_FRACTION,
    Scenario,
    check_geometry,
)
from flockzoo.geometry.segments import polygon_segments, ring_segments

__all__ = [
    "DEFAULT_CLEARANCE",
    "DEFAULT_JITTER",
    "DEFAULT_ROBOT_RADIUS",
    "RESOLUTION_FRACTION",
    "Scenario",
    "check_geometry",
    "grid_cells",
    "polygon_segments",
    "ring_segments",
    "spawn_pitch",
]
