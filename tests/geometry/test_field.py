"""Tests of flockzoo.geometry.field: the navigation field against the exact shortest path."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, box

import flockzoo.scenarios
from flockzoo.geometry import Scenario
from flockzoo.geometry.field import (
    build_field,
    clear_cache,
    exact_distance,
    shrunk_free_space,
)

R = 0.105
H = 0.05


def free_points(scenario: Scenario, count: int, seed: int = 0) -> np.ndarray:
    """`count` uniform random points of the shrunk free space, (count, 2)."""
    shrunk = shrunk_free_space(scenario, R)
    x0, y0, x1, y1 = shrunk.bounds
    rng = np.random.default_rng(seed)
    pts = rng.uniform([x0, y0], [x1, y1], (20 * count, 2))
    pts = pts[shapely.contains_xy(shrunk, pts[:, 0], pts[:, 1])]
    assert len(pts) >= count
    return pts[:count]


def room(**overrides: object) -> Scenario:
    """A 10 x 4 m room, straight path along y = 2, goal disc of radius 0.8 at (9, 2)."""
    kwargs: dict[str, object] = {
        "name": "room",
        "arena": box(0, 0, 10, 4),
        "obstacles": (),
        "path": LineString([(1.0, 2.0), (9.0, 2.0)]),
        "spawn_region": box(0.5, 1.5, 1.5, 2.5),
        "goal_radius": 0.8,
    }
    kwargs.update(overrides)
    return Scenario(**kwargs)  # type: ignore[arg-type]


def test_on_the_open_map_D_is_the_straight_distance_to_the_goal_disc():
    scenario = flockzoo.scenarios.make("open", n_agents=9, seed=0)
    field = build_field(scenario, R)
    pts = free_points(scenario, 300)
    straight = np.maximum(np.hypot(*(pts - scenario.goal).T) - scenario.goal_radius, 0.0)
    err = np.abs(field.distance_at(pts) - straight)
    assert np.median(err) < 0.005 and err.max() < 0.02, (np.median(err), err.max())
    assert np.allclose(exact_distance(scenario, R, pts), straight, atol=1e-9)


@pytest.mark.parametrize("name", ["corridor", "procedural_zigzag"])
def test_on_bent_maps_D_agrees_with_the_exact_shortest_path(name):
    scenario = flockzoo.scenarios.make(name, n_agents=9, seed=0)
    field = build_field(scenario, R)
    pts = free_points(scenario, 200)
    exact = exact_distance(scenario, R, pts)
    assert np.isfinite(exact).all()
    err = field.distance_at(pts) - exact
    # first order in the cell at corners (the raster's free cells keep off the rounded
    # corner): halves with the cell, see docs/navigation-field.md
    assert np.median(np.abs(err)) < 0.02 and np.abs(err).max() < 0.08, (err.min(), err.max())
    straight = np.hypot(*(pts - scenario.goal).T) - scenario.goal_radius
    assert (exact > straight + 0.5).any()  # the bend matters


@pytest.mark.parametrize("name", ["corridor", "warehouse", "procedural_zigzag"])
def test_D_is_zero_in_the_goal_nonnegative_finite_and_1_lipschitz(name):
    scenario = flockzoo.scenarios.make(name, n_agents=9, seed=0)
    field = build_field(scenario, R)
    d = field.distance
    assert np.isfinite(d).all() and (d >= 0).all()
    ys, xs = np.indices(field.shape)
    centres = np.stack([field.origin[0] + field.cell * xs, field.origin[1] + field.cell * ys], -1)
    in_goal = np.hypot(*np.moveaxis(centres - scenario.goal, -1, 0)) <= scenario.goal_radius
    assert (d[in_goal & field.free] == 0).all() and (in_goal & field.free).any()
    assert (d[field.free & ~in_goal] > 0).all()
    # between neighbouring reachable cells D changes by at most one cell (up to the scheme)
    ok = field.reachable
    for a, b, ka, kb in (
        (d[:, 1:], d[:, :-1], ok[:, 1:], ok[:, :-1]),
        (d[1:], d[:-1], ok[1:], ok[:-1]),
    ):
        both = ka & kb
        assert np.abs(a - b)[both].max() <= 1.01 * field.cell
    # and along free segments between random points
    pts = free_points(scenario, 400, seed=1)
    a, b = pts[:200], pts[200:]
    covered = shapely.covers(
        shrunk_free_space(scenario, R), shapely.linestrings(np.stack([a, b], 1))
    )
    gap = np.abs(field.distance_at(a) - field.distance_at(b))[covered]
    assert (gap <= np.hypot(*(a - b).T)[covered] + 2 * field.cell).all()


def test_direction_is_unit_and_following_it_reaches_the_goal_along_the_shortest_route():
    for name in ("corridor", "warehouse", "procedural_zigzag"):
        scenario = flockzoo.scenarios.make(name, n_agents=9, seed=0)
        field = build_field(scenario, R)
        assert np.allclose(np.hypot(field.direction[..., 0], field.direction[..., 1]), 1.0)
        x = np.asarray(scenario.spawn_region.centroid.coords[0])
        d0 = float(field.distance_at(x))
        step, length = 0.01, 0.0
        for _ in range(int(2 * d0 / step)):
            if np.hypot(*(x - scenario.goal)) <= scenario.goal_radius:
                break
            x = x + step * field.direction_at(x)
            length += step
        assert np.hypot(*(x - scenario.goal)) <= scenario.goal_radius, (name, x)
        assert abs(length - d0) <= 0.03 * d0, (name, length, d0)


def test_angle_at_is_atan2_of_the_direction_and_shapes_follow_the_points():
    field = build_field(flockzoo.scenarios.make("corridor", n_agents=9, seed=0), R)
    pts = np.random.default_rng(2).uniform(-1, 9, (3, 5, 2))
    u = field.direction_at(pts)
    assert u.shape == (3, 5, 2) and field.distance_at(pts).shape == (3, 5)
    assert np.allclose(field.angle_at(pts), np.arctan2(u[..., 1], u[..., 0]))
    dist, dx, dy, params = field.arrays()
    assert all(a.flags.c_contiguous and a.dtype == np.float64 for a in (dist, dx, dy, params))
    assert params.tolist() == [*field.origin, field.cell, 0.0]
    assert not dist.flags.writeable and field.arrays()[1] is dx


def test_the_field_is_cached_deterministic_and_keyed_by_the_robot_radius():
    scenario = flockzoo.scenarios.make("corridor", n_agents=9, seed=0)
    clear_cache()
    first = build_field(scenario, R)
    assert build_field(flockzoo.scenarios.make("corridor", n_agents=9, seed=0), R) is first
    other = build_field(scenario, 0.2)
    assert other is not first and (other.distance != first.distance).any()
    clear_cache()
    again = build_field(scenario, R)
    assert again is not first
    for name in ("distance", "direction", "free", "reachable"):
        assert np.array_equal(getattr(again, name), getattr(first, name))
    assert first.build_seconds < 1.0


def test_an_enclosed_pocket_gets_a_finite_flagged_distance():
    ring = box(6, 0.4, 7.5, 1.6).difference(box(6.3, 0.7, 7.2, 1.3))  # a hollow box
    field = build_field(room(obstacles=(ring,)), R)
    pocket = field.free & ~field.reachable
    assert pocket.any()
    assert np.isfinite(field.distance).all()
    assert field.distance[pocket].min() > field.distance[field.reachable].max()


def test_bad_inputs_raise_naming_the_scenario():
    scenario = room()
    for kwargs in (
        {"robot_radius": -0.1},
        {"robot_radius": np.nan},
        {"robot_radius": R, "cell": 0},
    ):
        with pytest.raises(ValueError, match="room"):
            build_field(scenario, **kwargs)  # type: ignore[arg-type]
    # the goal lies in a corner, closer to the walls than a robot radius
    corner = room(path=LineString([(1.0, 2.0), (9.97, 3.97)]), goal_radius=0.03)
    with pytest.raises(ValueError, match=r"room.*goal region"):
        build_field(corner, R)
    with pytest.raises(ValueError, match=r"room.*goal region"):
        exact_distance(corner, R, np.zeros((1, 2)))
    # a wall with a gap narrower than a robot: the spawn side cannot reach the goal
    wall = (box(4.9, 0, 5.1, 1.925), box(4.9, 2.075, 5.1, 4))
    with pytest.raises(ValueError, match=r"room.*spawn region"):
        build_field(room(obstacles=wall), R)
