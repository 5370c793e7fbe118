"""Scenarios from files: GeoJSON (full format) and WKT (minimal format).

Why GeoJSON: every GIS tool (QGIS, geojson.io, shapely's `mapping`) writes it, and feature
`properties` let one file say which polygon is the arena, which are obstacles, which line is
the path and where robots spawn. The format is documented in `docs/scenarios.md`:

```text
{"type": "FeatureCollection",
 "properties": {"name": "custom", "goal_radius": 1.0},          # optional
 "features": [
   {"type": "Feature", "properties": {"role": "arena"},    "geometry": <Polygon>},
   {"type": "Feature", "properties": {"role": "obstacle"}, "geometry": <Polygon>},  # 0..n
   {"type": "Feature", "properties": {"role": "path"},     "geometry": <LineString>},
   {"type": "Feature", "properties": {"role": "spawn"},    "geometry": <Polygon>}]}  # opt.
```

WKT is the minimal alternative: one `GEOMETRYCOLLECTION` whose first polygon is the arena,
whose single line string is the path and whose other polygons are obstacles (no spawn region,
default goal radius).

Both produce a [`Scenario`][flockzoo.geometry.Scenario], which validates the geometry; the loaders
add errors about the file's structure that name the offending feature index.

Files are untrusted input. Only regular files are read (a FIFO or device, also behind a
symlink, is refused before it is opened), at most `MAX_FILE_BYTES`, nested at most
`MAX_NESTING` levels deep; undecodable text, bad JSON/WKT, non-finite coordinates and
invalid polygons raise `ValueError` naming the file.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.errors
import shapely.wkt
from shapely.geometry import (
    GeometryCollection,
    LineString,
    MultiPolygon,
    Point,
    Polygon,
    box,
    shape,
)
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from flockzoo._files import read_text
from flockzoo.geometry import Scenario, check_geometry

DEFAULT_GOAL_RADIUS = 1.0
"""Goal radius [m] of a file that does not give one."""

DEFAULT_SPAWN_HALF_SIZE = 1.5
"""Half side [m] of the default spawn box around the path start (holds 49 TurtleBot3s when
unobstructed)."""

_ROLES = ("arena", "obstacle", "path", "spawn")

MAX_FILE_BYTES = 16 * 2**20
"""Largest scenario file read [bytes] (16 MiB); a hand-drawn map is a few kB, and a larger file
is refused before it is read rather than filling memory."""

MAX_NESTING = 32
"""Deepest nesting of JSON arrays/objects or WKT parentheses accepted (a GeoJSON
FeatureCollection needs 7); deeper input is refused instead of exhausting the parser's stack."""


def read_scenario_text(path: str | os.PathLike[str]) -> str:
    """The text of a scenario file, read safely (the checks are in the module docstring).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: not a regular file; larger than `MAX_FILE_BYTES`; not UTF-8 text.
        OSError: the file cannot be opened (e.g. no permission); the message names it.
    """
    return read_text(path, MAX_FILE_BYTES, limit_name="MAX_FILE_BYTES")


def _parse_json(text: str, source: str) -> Any:
    def refuse_constant(name: str) -> None:
        raise ValueError(f"non-finite number {name} (JSON has no NaN or Infinity)")

    try:
        data = json.loads(text, parse_constant=refuse_constant)
    except RecursionError as exc:
        raise ValueError(f"{source}: nested deeper than {MAX_NESTING} levels") from exc
    except ValueError as exc:  # json.JSONDecodeError and the checks above
        raise ValueError(f"{source}: not valid JSON: {exc}") from exc
    stack = [(data, 1)]
    while stack:  # iterative: the depth check itself must not recurse
        value, depth = stack.pop()
        if depth > MAX_NESTING:
            raise ValueError(f"{source}: nested deeper than {MAX_NESTING} levels")
        children = value.values() if isinstance(value, dict) else value
        if isinstance(value, dict | list):
            stack.extend((child, depth + 1) for child in children if isinstance(child, dict | list))
    return data


def _check_wkt_nesting(text: str, source: str) -> None:
    # WKT has no strings, so every parenthesis counts; numpy keeps a 16 MiB scan fast
    chars = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    depth = np.cumsum((chars == ord("(")).astype(np.int32) - (chars == ord(")")))
    if depth.size and int(depth.max()) > MAX_NESTING:
        raise ValueError(f"{source}: nested deeper than {MAX_NESTING} levels")


def _check_free_space_inputs(
    arena: Polygon, obstacles: list[Polygon] | tuple[Polygon, ...], source: str
) -> None:
    """Check arena and obstacles before the default spawn region is cut out of them."""
    check_geometry(arena, f"{source}: arena")
    for i, obstacle in enumerate(obstacles):
        check_geometry(obstacle, f"{source}: obstacle {i}")


def default_spawn_region(
    arena: Polygon,
    obstacles: tuple[Polygon, ...],
    start: Point,
    half_size: float = DEFAULT_SPAWN_HALF_SIZE,
) -> Polygon:
    """A square of half side `half_size` around `start`, clipped to free space.

    If clipping splits the square, the piece containing (or nearest to) `start` is kept, so
    robots never spawn on the far side of a thin wall.
    """
    free = arena.difference(unary_union(obstacles)) if obstacles else arena
    region = box(
        start.x - half_size, start.y - half_size, start.x + half_size, start.y + half_size
    ).intersection(free)
    pieces = [
        g for g in getattr(region, "geoms", [region]) if isinstance(g, Polygon) and g.area > 0
    ]
    if not pieces:
        raise ValueError(
            f"no free space within {half_size} m of the path start ({start.x:.3f}, {start.y:.3f}) "
            "for a default spawn region; add a 'spawn' feature"
        )
    return min(pieces, key=lambda g: g.distance(start))


def load_geojson(path: str | os.PathLike[str], name: str | None = None) -> Scenario:
    """Load a scenario from a GeoJSON FeatureCollection (format in the module docstring).

    Args:
        path: the `.geojson` / `.json` file.
        name: scenario name; default: the collection's `name` (top level or in
            `properties`), else the file's stem.

    Raises:
        ValueError: not a FeatureCollection; a feature without a known `properties.role`;
            a geometry of the wrong type for its role; a missing or duplicated arena, path or
            spawn; a bad goal radius; or any geometry problem
            [`Scenario`][flockzoo.geometry.Scenario] reports.
    """
    path = Path(path)
    data = _parse_json(read_scenario_text(path), str(path))
    return scenario_from_geojson(data, name=name, source=str(path), default_name=path.stem)


def _check_coordinates(geometry: Any, where: str) -> None:
    """Refuse coordinates that are not JSON numbers (`"0"` and `true` would be read as 0.0
    and 1.0 by shapely), in a geometry and the members of a GeometryCollection."""
    geometries, coordinates = [geometry], []
    while geometries:  # iterative, like the nesting check
        value = geometries.pop()
        if isinstance(value, dict):
            if "coordinates" in value:
                coordinates.append(value["coordinates"])
            members = value.get("geometries")
            geometries.extend(members if isinstance(members, list) else [])
    while coordinates:
        value = coordinates.pop()
        if isinstance(value, list):
            coordinates.extend(value)
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where}: coordinate {value!r} is not a number")


def scenario_from_geojson(
    data: dict[str, Any],
    name: str | None = None,
    *,
    source: str = "<geojson>",
    default_name: str = "geojson",
) -> Scenario:
    """Build a scenario from an already parsed GeoJSON FeatureCollection (see
    [`load_geojson`][flockzoo.scenarios.load_geojson]).

    `source` prefixes error messages (usually the file name).
    """
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{source}: expected a GeoJSON FeatureCollection, got {got!r}")
    features = data.get("features")
    if not isinstance(features, list):
        raise ValueError(f"{source}: FeatureCollection has no 'features' list")
    top = data.get("properties") or {}
    if not isinstance(top, dict):
        raise ValueError(f"{source}: top-level 'properties' must be an object")

    found: dict[str, list[tuple[int, Any, dict[str, Any]]]] = {role: [] for role in _ROLES}
    for index, feature in enumerate(features):
        where = f"{source}: feature {index}"
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise ValueError(f"{where}: expected a GeoJSON Feature object")
        props = feature.get("properties") or {}
        role = props.get("role") if isinstance(props, dict) else None
        if role not in _ROLES:
            raise ValueError(
                f"{where}: properties.role must be one of {list(_ROLES)}, got {role!r}"
            )
        if feature.get("geometry") is None:
            raise ValueError(f"{where} ({role}): has no geometry")
        _check_coordinates(feature["geometry"], f"{where} ({role})")
        try:
            geometry = shapely.force_2d(shape(feature["geometry"]))
        except Exception as exc:  # shapely raises several types for malformed geometry
            raise ValueError(f"{where} ({role}): malformed geometry: {exc}") from exc
        found[role].append((index, geometry, props))

    for role in ("arena", "path", "spawn"):
        if len(found[role]) > 1:
            indices = [i for i, _, _ in found[role]]
            raise ValueError(f"{source}: features {indices} all have role {role!r}; need one")
    for role in ("arena", "path"):
        if not found[role]:
            raise ValueError(f"{source}: no feature with properties.role = {role!r}")

    arena_index, arena, arena_props = found["arena"][0]
    _expect(arena, Polygon, f"{source}: feature {arena_index} (arena)")
    path_index, line, _ = found["path"][0]
    _expect(line, LineString, f"{source}: feature {path_index} (path)")
    obstacles: list[Polygon] = []
    for index, geometry, _ in found["obstacle"]:
        if isinstance(geometry, MultiPolygon):
            obstacles.extend(geometry.geoms)
        else:
            _expect(
                geometry, Polygon, f"{source}: feature {index} (obstacle)", extra=" or MultiPolygon"
            )
            obstacles.append(geometry)
    if found["spawn"]:
        spawn_index, spawn, _ = found["spawn"][0]
        _expect(spawn, Polygon, f"{source}: feature {spawn_index} (spawn)")
    else:
        _check_free_space_inputs(arena, obstacles, source)
        check_geometry(line, f"{source}: feature {path_index} (path)")
        spawn = _default_spawn(arena, tuple(obstacles), Point(line.coords[0]), source)

    goal_radius = _goal_radius(top, arena_props, source)
    scenario_name = name or top.get("name") or data.get("name") or default_name
    max_agents = top.get("max_agents")
    try:
        return Scenario(
            name=str(scenario_name),
            arena=arena,
            obstacles=tuple(obstacles),
            path=line,
            spawn_region=spawn,
            goal_radius=goal_radius,
            max_agents=max_agents,
        )
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc


def load_wkt(
    path: str | os.PathLike[str], name: str | None = None, goal_radius: float = DEFAULT_GOAL_RADIUS
) -> Scenario:
    """Load a scenario from a WKT `GEOMETRYCOLLECTION` (arena polygon first, one path line
    string, any further polygons are obstacles; spawn is the default box around the start).

    Raises:
        ValueError: not WKT, not a GEOMETRYCOLLECTION, no polygon, not exactly one line
            string, another geometry type, or a geometry problem
            [`Scenario`][flockzoo.geometry.Scenario] reports.
    """
    path = Path(path)
    source = str(path)
    text = read_scenario_text(path)
    _check_wkt_nesting(text, source)
    try:
        collection = shapely.force_2d(shapely.wkt.loads(text))
    except shapely.errors.ShapelyError as exc:
        raise ValueError(f"{source}: not valid WKT: {exc}") from exc
    if not isinstance(collection, GeometryCollection):
        raise ValueError(f"{source}: expected a GEOMETRYCOLLECTION, got {collection.geom_type}")
    polygons: list[Polygon] = []
    lines: list[LineString] = []
    for index, geometry in enumerate(collection.geoms):
        if isinstance(geometry, Polygon):
            polygons.append(geometry)
        elif isinstance(geometry, LineString):
            lines.append(geometry)
        else:
            raise ValueError(
                f"{source}: member {index} is a {geometry.geom_type}; expected POLYGON "
                "(arena first, then obstacles) or LINESTRING (the path)"
            )
    if not polygons:
        raise ValueError(f"{source}: no POLYGON; the first polygon is the arena")
    if len(lines) != 1:
        raise ValueError(f"{source}: need exactly one LINESTRING (the path), got {len(lines)}")
    arena, obstacles = polygons[0], tuple(polygons[1:])
    _check_free_space_inputs(arena, obstacles, source)
    check_geometry(lines[0], f"{source}: path")
    spawn = _default_spawn(arena, obstacles, Point(lines[0].coords[0]), source)
    try:
        return Scenario(
            name=name or path.stem,
            arena=arena,
            obstacles=obstacles,
            path=lines[0],
            spawn_region=spawn,
            goal_radius=goal_radius,
        )
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc


def _default_spawn(
    arena: Polygon, obstacles: tuple[Polygon, ...], start: Point, source: str
) -> Polygon:
    try:
        return default_spawn_region(arena, obstacles, start)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc


def _expect(geometry: Any, kind: type[BaseGeometry], where: str, extra: str = "") -> None:
    if not isinstance(geometry, kind) or geometry.is_empty:
        got = geometry.geom_type if hasattr(geometry, "geom_type") else type(geometry).__name__
        raise ValueError(f"{where}: geometry must be a non-empty {kind.__name__}{extra}, got {got}")


def _goal_radius(top: dict[str, Any], arena_props: dict[str, Any], source: str) -> float:
    values = [v for v in (top.get("goal_radius"), arena_props.get("goal_radius")) if v is not None]
    if len(values) == 2 and values[0] != values[1]:
        raise ValueError(
            f"{source}: goal_radius given twice with different values ({values[0]} at top "
            f"level, {values[1]} on the arena)"
        )
    radius = values[0] if values else DEFAULT_GOAL_RADIUS
    if (
        not isinstance(radius, numbers.Real)
        or isinstance(radius, bool)
        or not math.isfinite(radius)
        or radius <= 0
    ):
        raise ValueError(f"{source}: goal_radius must be a number > 0, got {radius!r}")
    return float(radius)
