"""Tests of flockzoo.scenarios: registry, built-ins, spawn placement, file loaders."""

from __future__ import annotations

import copy
import json
import time
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, box, mapping

from flockzoo import scenarios
from flockzoo.geometry import DEFAULT_CLEARANCE, DEFAULT_JITTER, Scenario
from flockzoo.scenarios import registry

R = 0.105
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "scenarios" / "custom.geojson"
REQUIRED = ("open", "corridor", "obstacles", "warehouse")
POPULATIONS = (1, 9, 16, 25, 100)


@cache
def built(name: str, n: int, seed: int = 0, robot_radius: float = R) -> Scenario:
    return scenarios.make(name, n, seed=seed, robot_radius=robot_radius)


def check_spawn(
    sc: Scenario, poses: np.ndarray, n: int, r: float, clearance: float = DEFAULT_CLEARANCE
) -> None:
    """Poses are (n, 3), finite, headings in [-pi, pi), bodies ``clearance`` inside the spawn
    region and free space, and pairwise centre distances >= 2 (r + clearance) >= 2 r."""
    assert poses.shape == (n, 3) and poses.dtype == np.float64
    assert np.all(np.isfinite(poses))
    assert np.all((poses[:, 2] >= -np.pi) & (poses[:, 2] < np.pi))
    xy = poses[:, :2]
    for region in (sc.spawn_region, sc.free_space):
        assert np.all(shapely.contains_xy(region, xy[:, 0], xy[:, 1]))
        dist = shapely.distance(shapely.points(xy), region.boundary)
        assert np.all(dist >= r + clearance - 1e-9)
    if n > 1:
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 2 * (r + clearance) - 1e-9
        assert d.min() >= 2 * r


# ------------------------------------------------------------------------------ registry


def test_required_names_registered() -> None:
    assert set(REQUIRED) <= set(scenarios.names())
    assert scenarios.names() == sorted(scenarios.names())


def test_unknown_name_lists_names() -> None:
    with pytest.raises(ValueError, match="unknown scenario 'nope'") as info:
        scenarios.make("nope")
    for name in REQUIRED:
        assert name in str(info.value)


def test_make_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="n_agents"):
        scenarios.make("open", 0)
    with pytest.raises(ValueError, match="seed"):
        scenarios.make("open", 9, seed=-1)
    with pytest.raises(ValueError, match="robot_radius"):
        scenarios.make("open", 9, robot_radius=0)
    with pytest.raises(TypeError):
        scenarios.make(42)  # type: ignore[arg-type]


def test_register_custom_builder_and_duplicates() -> None:
    name = "test-tiny-room"

    @scenarios.register(name)
    def tiny(n_agents: int, seed: int, robot_radius: float) -> Scenario:
        return Scenario(
            name=name,
            arena=box(0, 0, 6, 3),
            obstacles=(),
            path=LineString([(1, 1.5), (5, 1.5)]),
            spawn_region=box(0.2, 0.5, 2.2, 2.5),
            goal_radius=1.0,
        )

    try:
        assert name in scenarios.names()
        assert scenarios.make(name, 4).name == name
        with pytest.raises(ValueError, match="already registered"):
            scenarios.register(name)(tiny)
        with pytest.raises(ValueError, match="capacity 16"):
            scenarios.make(name, 17)
    finally:
        registry._BUILDERS.pop(name)
    for bad in ("", " open", "room.geojson", "a/b"):
        with pytest.raises(ValueError):
            scenarios.register(bad)


def test_make_passes_scenario_through_after_validation() -> None:
    sc = built("open", 9)
    assert scenarios.make(sc, 9) is sc
    with pytest.raises(ValueError, match="capacity"):
        scenarios.make(sc, 500)


# ----------------------------------------------------------------------------- built-ins


@pytest.mark.parametrize("n", POPULATIONS)
@pytest.mark.parametrize("name", (*REQUIRED, "doorway"))
def test_builtin_valid_for_population(name: str, n: int) -> None:
    sc = built(name, n)
    sc.validate(n, R)  # make() already did; explicit for the record
    assert sc.name == name
    assert sc.free_space.covers(sc.path)
    assert sc.path.distance(sc.free_space.boundary) >= R
    assert sc.free_space.covers(sc.spawn_region)
    assert sc.spawn_region.contains(shapely.Point(sc.start))
    assert sc.max_agents is not None and sc.max_agents >= n
    assert scenarios.spawn_capacity(sc, R) >= n
    segs = sc.wall_segments()
    assert segs.ndim == 2 and segs.shape[1] == 4 and len(segs) >= 4
    # sized to the robots: the front of the flock covers 8 m, about half an episode
    front = sc.path.length - 0.5 * scenarios.spawn_side(n, R)
    assert 7.5 <= front <= 9.0
    assert sc.goal_radius >= 1.0
    check_spawn(sc, scenarios.spawn_poses(sc, n, R, np.random.default_rng(n)), n, R)


def test_spawn_region_and_arena_grow_with_population() -> None:
    for name in REQUIRED:
        small, large = built(name, 9), built(name, 100)
        assert large.spawn_region.area > small.spawn_region.area
        assert large.arena.area > small.arena.area


def test_corridor_has_one_right_angle_bend() -> None:
    pts = built("corridor", 9).path_points()
    assert len(pts) == 3
    a, b = pts[1] - pts[0], pts[2] - pts[1]
    assert abs(np.dot(a, b)) < 1e-9
    assert min(np.linalg.norm(a), np.linalg.norm(b)) > 3.0
    # the corridor is wide enough for the flock: at least 2.5 m, wider than the spawn square
    sc = built("corridor", 100)
    assert sc.path.distance(sc.free_space.boundary) >= 0.5 * max(2.5, scenarios.spawn_side(100, R))


@pytest.mark.parametrize("n", [1, 9, 49, 200])
def test_corridor_right_is_the_mirror_image_of_corridor(n: int) -> None:
    left, right = built("corridor", n), built("corridor_right", n)
    ly, ry = left.spawn_region.centroid.y, right.spawn_region.centroid.y

    def mirrored(geometry):  # right's geometry reflected onto left's spawn line
        flipped = shapely.affinity.scale(geometry, 1.0, -1.0, origin=(0.0, ry))
        return shapely.affinity.translate(flipped, 0.0, ly - ry)

    for part in ("arena", "path", "spawn_region"):
        ours, theirs = getattr(left, part), mirrored(getattr(right, part))
        assert ours.symmetric_difference(theirs).area < 1e-9, part
        assert ours.hausdorff_distance(theirs) < 1e-9, part
    assert right.goal_radius == left.goal_radius and right.obstacles == ()
    (x0, y0), (x1, y1), (x2, y2) = right.path_points()
    cross = (x1 - x0) * (y2 - y1) - (y1 - y0) * (x2 - x1)
    assert cross < 0  # a right turn (left's is a left turn)


def test_obstacles_seeded() -> None:
    a, b = built("obstacles", 9, 0), built("obstacles", 9, 1)
    fresh = scenarios.make("obstacles", 9, seed=0)
    assert fresh == a
    np.testing.assert_array_equal(fresh.wall_segments(), a.wall_segments())
    assert a != b
    assert len(a.obstacles) >= 5 and len(b.obstacles) >= 5
    assert not np.array_equal(a.wall_segments()[4:8], b.wall_segments()[4:8])


def test_obstacles_clear_of_path_spawn_goal() -> None:
    for seed in range(4):
        sc = scenarios.make("obstacles", 25, seed=seed)
        union = shapely.union_all(sc.obstacles)
        assert union.distance(sc.path) >= 1.0 - 1e-9
        assert union.distance(sc.spawn_region) >= 0.5 - 1e-9
        assert union.distance(sc.goal_region) > 0.0


def test_warehouse_has_racks_on_both_sides_of_path() -> None:
    sc = built("warehouse", 9)
    y = sc.start[1]
    below = [o for o in sc.obstacles if o.bounds[3] < y]
    above = [o for o in sc.obstacles if o.bounds[1] > y]
    assert len(below) == len(above) >= 3
    for rack in sc.obstacles:
        minx, miny, maxx, maxy = rack.bounds
        assert maxy - miny >= 5 * (maxx - minx)  # long and thin


def test_builtins_are_fast_to_build() -> None:
    t0 = time.perf_counter()
    for name in REQUIRED:
        scenarios.make(name, 100, seed=123)
    assert time.perf_counter() - t0 < 2.0


# ------------------------------------------------------------------------- spawn placement


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(REQUIRED),
    n=st.sampled_from(POPULATIONS),
    fill=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_spawn_poses_properties(name: str, n: int, fill: float, seed: int) -> None:
    sc = built(name, n)
    capacity = scenarios.spawn_capacity(sc, R)
    k = max(1, round(fill * capacity))
    check_spawn(sc, scenarios.spawn_poses(sc, k, R, np.random.default_rng(seed)), k, R)


@settings(max_examples=15, deadline=None)
@given(robot_radius=st.floats(0.03, 0.3), n=st.integers(1, 30), seed=st.integers(0, 1000))
def test_spawn_poses_any_robot_size(robot_radius: float, n: int, seed: int) -> None:
    sc = scenarios.make("open", n, robot_radius=robot_radius)
    poses = scenarios.spawn_poses(sc, n, robot_radius, np.random.default_rng(seed))
    check_spawn(sc, poses, n, robot_radius)


def test_spawn_poses_deterministic_and_seed_dependent() -> None:
    sc = built("open", 25)
    a = scenarios.spawn_poses(sc, 25, R, np.random.default_rng(7))
    b = scenarios.spawn_poses(sc, 25, R, np.random.default_rng(7))
    c = scenarios.spawn_poses(sc, 25, R, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    rng = np.random.default_rng(7)
    first, second = (scenarios.spawn_poses(sc, 25, R, rng) for _ in range(2))
    assert not np.allclose(first, second)  # successive resets differ


def test_spawn_poses_custom_clearance() -> None:
    sc = built("open", 9)
    poses = scenarios.spawn_poses(sc, 4, R, np.random.default_rng(0), clearance=0.2)
    check_spawn(sc, poses, 4, R, clearance=0.2)
    assert scenarios.spawn_capacity(sc, R, clearance=0.2) < scenarios.spawn_capacity(sc, R)
    assert len(sc.spawn_cells(R, 0.2, DEFAULT_JITTER)) == scenarios.spawn_capacity(sc, R, 0.2)


def test_too_many_robots_mentions_capacity() -> None:
    sc = built("open", 9)
    capacity = scenarios.spawn_capacity(sc, R)
    assert capacity == 16
    with pytest.raises(ValueError, match=f"capacity {capacity}"):
        scenarios.spawn_poses(sc, capacity + 1, R, np.random.default_rng(0))
    with pytest.raises(ValueError, match=f"capacity {capacity}"):
        sc.validate(capacity + 1, R)
    with pytest.raises(ValueError, match="n_agents"):
        scenarios.spawn_poses(sc, 0, R, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        scenarios.spawn_poses(sc, 3, R, 0)  # type: ignore[arg-type]


def test_spawn_poses_fast_at_100() -> None:
    sc = built("warehouse", 100)
    rng = np.random.default_rng(0)
    scenarios.spawn_poses(sc, 100, R, rng)  # warm the cell cache
    t0 = time.perf_counter()
    for _ in range(50):
        scenarios.spawn_poses(sc, 100, R, rng)
    assert (time.perf_counter() - t0) / 50 < 5e-3


# ----------------------------------------------------------------------------- GeoJSON/WKT


def example_data() -> dict:
    return json.loads(EXAMPLE.read_text())


def write(tmp_path: Path, data: dict, name: str = "bad.geojson") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_example_geojson_loads_and_validates() -> None:
    sc = scenarios.load_geojson(EXAMPLE)
    assert sc.name == "custom"
    assert len(sc.obstacles) == 3 and len(sc.path_points()) >= 3  # bent path
    sc.validate(9, R)
    via_make = scenarios.make(EXAMPLE, 9)
    assert via_make == sc
    assert scenarios.make(str(EXAMPLE), 9) == sc
    check_spawn(sc, scenarios.spawn_poses(sc, 9, R, np.random.default_rng(0)), 9, R)


def test_geojson_default_spawn_and_goal_radius(tmp_path: Path) -> None:
    data = example_data()
    data["features"] = [f for f in data["features"] if f["properties"]["role"] != "spawn"]
    del data["properties"]
    sc = scenarios.load_geojson(write(tmp_path, data, "plain.json"), name="plain")
    assert sc.name == "plain" and sc.goal_radius == 1.0
    start = shapely.Point(sc.start)
    assert sc.spawn_region.contains(start)
    minx, miny, maxx, maxy = sc.spawn_region.bounds
    assert maxx - minx <= 3.0 + 1e-9 and maxy - miny <= 3.0 + 1e-9
    sc.validate(9, R)


def _drop(role: str) -> dict:
    data = example_data()
    data["features"] = [f for f in data["features"] if f["properties"]["role"] != role]
    return data


def _retype(role: str, geometry: object) -> dict:
    data = example_data()
    for f in data["features"]:
        if f["properties"]["role"] == role:
            f["geometry"] = mapping(geometry)
    return data


def _extra(role: str) -> dict:
    data = example_data()
    data["features"].append(
        copy.deepcopy(next(f for f in data["features"] if f["properties"]["role"] == role))
    )
    return data


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (_drop("arena"), "no feature with properties.role = 'arena'"),
        (_drop("path"), "no feature with properties.role = 'path'"),
        (_extra("arena"), r"features \[0, 6\] all have role 'arena'"),
        (
            _retype("arena", LineString([(0, 0), (1, 1)])),
            "feature 0 \\(arena\\): geometry must be a non-empty Polygon, got LineString",
        ),
        (
            _retype("path", box(1, 1, 2, 2)),
            "feature 4 \\(path\\): geometry must be a non-empty LineString, got Polygon",
        ),
        (_retype("obstacle", LineString([(0, 0), (1, 1)])), "feature 1 \\(obstacle\\)"),
        (_retype("path", LineString([(1.6, 2.5), (3.8, 4.2)])), "path leaves free space"),
        (_retype("path", LineString([(1.6, 2.5), (20, 2.5)])), "path leaves free space"),
        (_retype("spawn", box(3, 3.5, 4, 4.5)), "spawn_region is not inside free space"),
        ({"type": "Feature"}, "expected a GeoJSON FeatureCollection"),
        (
            {
                "type": "FeatureCollection",
                "features": [{"type": "Feature", "geometry": None, "properties": {"role": "wall"}}],
            },
            "feature 0: properties.role must be one of",
        ),
        ({**example_data(), "properties": {"goal_radius": -1}}, "goal_radius must be"),
    ],
)
def test_bad_geojson_raises_clear_error(tmp_path: Path, data: dict, match: str) -> None:
    path = write(tmp_path, data)
    with pytest.raises(ValueError, match=match) as info:
        scenarios.make(path, 9)
    assert "bad.geojson" in str(info.value)


def test_geojson_not_json(tmp_path: Path) -> None:
    path = tmp_path / "broken.geojson"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        scenarios.load_geojson(path)
    with pytest.raises(FileNotFoundError):
        scenarios.make(tmp_path / "missing.geojson")


def test_geojson_too_many_robots() -> None:
    with pytest.raises(ValueError, match="capacity 20"):
        scenarios.make(EXAMPLE, 21)


def test_wkt_loader(tmp_path: Path) -> None:
    text = (
        "GEOMETRYCOLLECTION (POLYGON ((0 0, 10 0, 10 6, 0 6, 0 0)), "
        "LINESTRING (2 3, 6 3, 8 5), POLYGON ((4 4, 5 4, 5 5, 4 5, 4 4)))"
    )
    path = tmp_path / "room.wkt"
    path.write_text(text)
    sc = scenarios.make(path, 9)
    assert sc.name == "room" and len(sc.obstacles) == 1 and sc.goal_radius == 1.0
    np.testing.assert_array_equal(sc.goal, [8, 5])
    bad = tmp_path / "bad.wkt"
    bad.write_text("GEOMETRYCOLLECTION (POLYGON ((0 0, 10 0, 10 6, 0 6, 0 0)))")
    with pytest.raises(ValueError, match="exactly one LINESTRING"):
        scenarios.make(bad)
    bad.write_text("POLYGON ((0 0, 10 0, 10 6, 0 6, 0 0))")
    with pytest.raises(ValueError, match="expected a GEOMETRYCOLLECTION"):
        scenarios.make(bad)
    bad.write_text("GEOMETRYCOLLECTION (POLYGON ((0 0, 1 0")
    with pytest.raises(ValueError, match="not valid WKT"):
        scenarios.make(bad)


@pytest.mark.parametrize("bad", ["0", True, None, {"x": 0}])
def test_geojson_coordinates_that_are_not_numbers_are_refused(tmp_path: Path, bad) -> None:
    data = example_data()
    arena = data["features"][0]
    assert arena["properties"]["role"] == "arena"
    ring = arena["geometry"]["coordinates"][0]
    ring[1] = [bad, ring[1][1]]
    with pytest.raises(ValueError, match=r"feature 0 \(arena\): coordinate .* is not a number"):
        scenarios.load_geojson(write(tmp_path, data))


def _square(x0: float, y0: float, x1: float, y1: float) -> dict:
    return mapping(box(x0, y0, x1, y1))


def test_an_error_about_a_scenario_file_names_its_path_not_its_own_name(tmp_path) -> None:
    import flockzoo

    goal_too_big = {
        "type": "FeatureCollection",
        "properties": {"name": "/etc/looks-like-a-path", "goal_radius": 50},
        "features": [
            {"type": "Feature", "properties": {"role": "arena"}, "geometry": _square(0, 0, 10, 10)},
            {"type": "Feature", "properties": {"role": "path"},
             "geometry": {"type": "LineString", "coordinates": [[1, 1], [1, 9], [9, 9]]}},
        ],
    }  # fmt: skip
    path = tmp_path / "map.geojson"
    path.write_text(json.dumps(goal_too_big))
    with pytest.raises(ValueError, match=f"^{path}: "):
        flockzoo.parallel_env(n_agents=9, scenario=str(path)).reset(seed=0)
    with pytest.raises(ValueError, match=f"^{path}: "):  # a Path as well as a string
        flockzoo.parallel_env(n_agents=9, scenario=path).reset(seed=0)
