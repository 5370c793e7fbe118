"""Tests of flockzoo.geometry: Scenario validation, derived arrays, the spawn grid."""

from __future__ import annotations

import ast
import dataclasses
import itertools
import pickle
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box

from flockzoo.config import FlockConfig
from flockzoo.geometry import (
    DEFAULT_CLEARANCE,
    DEFAULT_JITTER,
    DEFAULT_ROBOT_RADIUS,
    Scenario,
    grid_cells,
    spawn_pitch,
)

R = DEFAULT_ROBOT_RADIUS


def make_scenario(**overrides: object) -> Scenario:
    """A 10 x 5 m room with one box obstacle above a straight path."""
    kwargs: dict[str, object] = {
        "name": "room",
        "arena": box(0, 0, 10, 5),
        "obstacles": (box(4, 3.5, 5, 4.5),),
        "path": LineString([(1.2, 2.5), (9, 2.5)]),
        "spawn_region": box(0.2, 1.5, 2.2, 3.5),
        "goal_radius": 1.0,
    }
    kwargs.update(overrides)
    return Scenario(**kwargs)  # type: ignore[arg-type]


def edges(polygon: Polygon) -> set[tuple[float, ...]]:
    coords = list(polygon.exterior.coords)
    return {tuple(a + b) for a, b in itertools.pairwise(coords)}


# ------------------------------------------------------------------------- happy path


def test_default_radius_matches_flock_config() -> None:
    assert FlockConfig().robot_radius == DEFAULT_ROBOT_RADIUS


def test_scenario_views() -> None:
    sc = make_scenario()
    assert sc.free_space.area == pytest.approx(50 - 1)
    np.testing.assert_array_equal(sc.goal, [9.0, 2.5])
    assert sc.goal.dtype == np.float64 and sc.goal.shape == (2,)
    assert sc.goal_region.contains(Point(9.9, 2.5))
    assert not sc.goal_region.contains(Point(10.1, 2.5))
    assert sc.bounds == (0.0, 0.0, 10.0, 5.0)
    pts = sc.path_points()
    assert pts.shape == (2, 2) and pts.dtype == np.float64
    np.testing.assert_array_equal(pts, [[1.2, 2.5], [9, 2.5]])
    assert isinstance(sc.obstacles, tuple)
    # 2 m spawn square, pitch 0.41 m, 0.205 m margin -> 4 x 4 cells
    assert sc.max_agents == 16
    sc.validate(16, R)


def test_obstacle_list_becomes_tuple_and_scenario_is_hashable_and_picklable() -> None:
    sc = make_scenario(obstacles=[box(4, 3.5, 5, 4.5)])
    assert isinstance(sc.obstacles, tuple)
    assert sc == make_scenario() and hash(sc) == hash(make_scenario())
    clone = pickle.loads(pickle.dumps(sc))
    assert clone == sc
    np.testing.assert_array_equal(clone.wall_segments(), sc.wall_segments())


def test_wall_segments_every_edge_once_and_cached() -> None:
    hole = box(6, 1, 7, 2)
    arena = Polygon(box(0, 0, 10, 5).exterior.coords, [hole.exterior.coords])
    obstacle = Point(3, 4).buffer(0.4, quad_segs=4)
    sc = make_scenario(arena=arena, obstacles=(obstacle,))
    segs = sc.wall_segments()
    assert segs.ndim == 2 and segs.shape[1] == 4 and segs.dtype == np.float64
    assert len(segs) == 4 + 4 + 16  # arena exterior, arena hole, 16-gon obstacle
    rows = {tuple(row) for row in segs.tolist()}
    assert edges(box(0, 0, 10, 5)) <= rows
    hole_coords = list(arena.interiors[0].coords)
    assert {tuple(a + b) for a, b in itertools.pairwise(hole_coords)} <= rows
    assert edges(obstacle) <= rows
    assert sc.wall_segments() is segs  # computed once
    with pytest.raises(ValueError):
        segs[0, 0] = 1.0  # read-only cache


def test_wall_segments_drop_repeated_vertices() -> None:
    arena = Polygon([(0, 0), (10, 0), (10, 0), (10, 5), (0, 5)])
    assert make_scenario(arena=arena).wall_segments().shape == (4 + 4, 4)


def test_replace_gives_fresh_cache() -> None:
    sc = make_scenario()
    moved = dataclasses.replace(sc, path=LineString([(1.2, 2.5), (8, 1.5)]))
    np.testing.assert_array_equal(moved.goal, [8, 1.5])
    assert moved.path_points()[-1].tolist() == [8, 1.5]


def test_summary_keys() -> None:
    info = make_scenario().summary()
    assert info["arena_width"] == 10 and info["obstacles"] == 1
    assert info["path_length"] == pytest.approx(7.8)
    assert info["spawn_capacity"] == 16


# ----------------------------------------------------------------------- construction errors


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"arena": Polygon()}, "arena is empty"),
        ({"arena": Polygon([(0, 0), (10, 5), (10, 0), (0, 5)])}, "arena polygon is invalid"),
        ({"arena": MultiPolygon([box(0, 0, 10, 5)])}, "arena must be a shapely Polygon"),
        ({"obstacles": (box(4, 3.5, 5, 6),)}, "obstacle 0 extends .* outside the arena"),
        ({"obstacles": (box(20, 20, 21, 21),)}, "obstacle 0 lies entirely outside"),
        (
            {"obstacles": (box(4, 3.5, 5, 4.5), Polygon([(1, 1), (2, 2), (2, 1), (1, 2)]))},
            "obstacle 1 is invalid",
        ),
        ({"obstacles": (Point(1, 1),)}, "obstacle 0 must be a shapely Polygon"),
        ({"obstacles": box(4, 3.5, 5, 4.5)}, "obstacles must be a sequence"),
        ({"obstacles": (box(0, 0, 10, 5),)}, "cover the whole arena"),
        ({"path": LineString([(1, 2.5), (1, 2.5)])}, "at least 2 distinct points"),
        ({"path": LineString([(1, 2.5), (4.5, 4.0)])}, "path leaves free space"),
        ({"path": LineString([(1, 2.5), (12, 2.5)])}, "path leaves free space"),
        ({"path": Point(1, 1)}, "path must be a shapely LineString"),
        ({"spawn_region": box(3.8, 3.0, 4.8, 4.0)}, "spawn_region is not inside free space"),
        ({"spawn_region": box(-1, 1, 1, 3)}, "spawn_region is not inside free space"),
        ({"spawn_region": Polygon()}, "spawn_region is empty"),
        ({"goal_radius": 0.0}, "goal_radius must be"),
        ({"goal_radius": float("nan")}, "goal_radius must be"),
        ({"max_agents": 0}, "max_agents must be"),
        ({"name": ""}, "name must be a non-empty string"),
    ],
)
def test_construction_errors_name_the_problem(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match) as info:
        make_scenario(**overrides)
    if "name" not in overrides:
        assert "'room'" in str(info.value)


def test_path_error_says_where() -> None:
    with pytest.raises(ValueError, match=r"at \(4\.\d+, \d\.\d+\)"):
        make_scenario(path=LineString([(1, 2.5), (4.5, 4.0)]))


# ------------------------------------------------------------------------ validate(n, r)


def test_validate_rejects_bad_population() -> None:
    sc = make_scenario()
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="n_agents must be an int >= 1"):
            sc.validate(bad, R)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="robot_radius"):
        sc.validate(4, 0.0)


def test_validate_capacity_message() -> None:
    with pytest.raises(ValueError, match=r"holds at most 16 robots .*capacity 16.*asked for 17"):
        make_scenario().validate(17, R)
    make_scenario().validate(36, 0.05)  # smaller robots fit more: pitch 0.3 m, 6 x 6


def test_validate_path_clearance() -> None:
    sc = make_scenario(path=LineString([(1.2, 2.5), (4.5, 3.4)]))  # ends 0.1 m below the box
    sc.validate(1, 0.05)
    with pytest.raises(ValueError, match=r"path passes 0\.100 m from a wall or obstacle"):
        sc.validate(1, R)


def test_declared_max_agents_is_enforced() -> None:
    sc = make_scenario(max_agents=5)
    assert sc.max_agents == 5
    sc.validate(5, R)
    with pytest.raises(ValueError, match="max_agents=5"):
        sc.validate(6, R)


# ----------------------------------------------------------------------------- spawn grid


def test_spawn_pitch_default_is_2r_plus_20cm() -> None:
    assert spawn_pitch(R) == pytest.approx(2 * R + 0.2)
    with pytest.raises(ValueError):
        spawn_pitch(-1.0)


def test_grid_cells_rectangle_count() -> None:
    # 2 m square: usable 2 - 2 * 0.205 = 1.59 m -> 1 + floor(1.59 / 0.41) = 4 per row
    cells = grid_cells(box(0, 0, 2, 2), R)
    assert cells.shape == (16, 2) and cells.dtype == np.float64
    np.testing.assert_allclose(cells.mean(axis=0), [1, 1])
    assert grid_cells(box(0, 0, 0.3, 5), R).shape == (0, 2)
    assert grid_cells(Polygon(), R).shape == (0, 2)


@settings(max_examples=40, deadline=None)
@given(
    cx=st.floats(-5, 5),
    cy=st.floats(-5, 5),
    radius=st.floats(0.3, 1.5),
    robot_radius=st.floats(0.05, 0.3),
    clearance=st.floats(0.0, 0.2),
    jitter=st.floats(0.0, 0.2),
    hole=st.booleans(),
)
def test_grid_cells_keep_jitter_disc_inside(
    cx: float,
    cy: float,
    radius: float,
    robot_radius: float,
    clearance: float,
    jitter: float,
    hole: bool,
) -> None:
    """Any point within ``jitter`` of a kept cell keeps a body ``clearance`` inside the region,
    and cells are a pitch apart, whatever the region's shape (disc, disc with a hole)."""
    region = Point(cx, cy).buffer(radius)
    if hole:
        region = region.difference(Point(cx + 0.3 * radius, cy).buffer(0.3 * radius))
    cells = grid_cells(region, robot_radius, clearance, jitter)
    if len(cells) == 0:
        return
    margin = robot_radius + clearance + jitter
    assert np.all(shapely.contains_xy(region, cells[:, 0], cells[:, 1]))
    dist = shapely.distance(shapely.points(cells), region.boundary)
    assert np.all(dist >= margin - 1e-9)
    if len(cells) > 1:
        d = np.linalg.norm(cells[:, None] - cells[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        assert d.min() >= spawn_pitch(robot_radius, clearance, jitter) - 1e-9


def test_spawn_cells_cached_per_size() -> None:
    sc = make_scenario()
    a = sc.spawn_cells(R)
    assert sc.spawn_cells(R) is a
    assert sc.spawn_cells(R, DEFAULT_CLEARANCE, DEFAULT_JITTER) is a
    assert len(sc.spawn_cells(0.05)) > len(a)
    assert not a.flags.writeable


# ------------------------------------------------------------------------------- layering

FORBIDDEN = {"torch", "torchrl", "gymnasium", "gym", "pettingzoo", "tensordict", "vmas"}


@pytest.mark.parametrize("package", ["geometry", "scenarios"])
def test_no_rl_imports(package: str) -> None:
    """geometry/ and scenarios/ are the bottom of the stack: numpy + shapely only, and
    geometry never imports upward (scenarios -> geometry, never the reverse)."""
    root = Path(__file__).resolve().parents[1] / "flockzoo" / package
    # flockzoo._files (reading untrusted files safely) is a standard-library-only leaf
    allowed_flockzoo = {"flockzoo.geometry", "flockzoo._files"} | (
        {"flockzoo.scenarios"} if package == "scenarios" else set()
    )
    for source in root.rglob("*.py"):
        tree = ast.parse(source.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                modules = [node.module]
            else:
                continue
            for module in modules:
                top = module.split(".")[0]
                assert top not in FORBIDDEN, f"{source.name} imports {module}"
                if top == "flockzoo":
                    assert any(
                        module == a or module.startswith(a + ".") for a in allowed_flockzoo
                    ), f"{source.name} imports {module}"


def test_a_huge_spawn_region_fails_fast_instead_of_building_gigabytes(tmp_path) -> None:
    import json
    import time

    from shapely.geometry import LineString, mapping

    from flockzoo import scenarios
    from flockzoo.geometry.packing import MAX_GRID_CELLS

    def feature(role, geometry):
        return {"type": "Feature", "properties": {"role": role}, "geometry": mapping(geometry)}

    data = {
        "type": "FeatureCollection",
        "features": [
            feature("arena", box(-1010, -1010, 1010, 1010)),
            feature("path", LineString([(-900, 0), (900, 0)])),
            feature("spawn", box(-1000, -1000, 1000, 1000)),  # inside the 2048 m limit
        ],
    }
    path = tmp_path / "huge.geojson"
    path.write_text(json.dumps(data))
    assert path.stat().st_size < 1000
    started = time.perf_counter()
    with pytest.raises(ValueError, match="MAX_GRID_CELLS"):
        scenarios.load_geojson(path)
    assert time.perf_counter() - started < 5.0
    assert len(grid_cells(box(-100, -100, 100, 100), R)) < MAX_GRID_CELLS  # large maps still build
