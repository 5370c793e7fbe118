"""flock_v1's success needs the goal region to hold the flock (flockzoo.scenarios.goal)."""

from __future__ import annotations

import json

import pytest

from flockzoo.batched import BatchedFlock
from flockzoo.scenarios import goal


def _geojson(path, goal_radius: float) -> str:
    """A 12 m x 6 m room, spawn square on the left, path to the right, the given goal."""
    arena = [[0, 0], [12, 0], [12, 6], [0, 6], [0, 0]]
    spawn = [[0.5, 2.0], [2.5, 2.0], [2.5, 4.0], [0.5, 4.0], [0.5, 2.0]]
    data = {
        "type": "FeatureCollection",
        "properties": {"name": "small_goal", "goal_radius": goal_radius},
        "features": [
            {"type": "Feature", "properties": {"role": "arena"},
             "geometry": {"type": "Polygon", "coordinates": [arena]}},
            {"type": "Feature", "properties": {"role": "spawn"},
             "geometry": {"type": "Polygon", "coordinates": [spawn]}},
            {"type": "Feature", "properties": {"role": "path"},
             "geometry": {"type": "LineString", "coordinates": [[1.5, 3.0], [10.0, 3.0]]}},
        ],
    }  # fmt: skip
    file = path / "small_goal.geojson"
    file.write_text(json.dumps(data))
    return str(file)


def test_a_users_goal_too_small_for_the_flock_is_refused_naming_the_file_and_radius(tmp_path):
    source = _geojson(tmp_path, goal_radius=0.4)
    with pytest.raises(
        ValueError, match=r"small_goal\.geojson.*goal_radius of at least \d+\.\d+ m"
    ):
        BatchedFlock(1, 9, source)
    BatchedFlock(1, 9, source, version=0)  # flock_v0's centroid test needs no room


def test_the_radius_named_in_the_error_is_enough(tmp_path):
    source = _geojson(tmp_path, goal_radius=0.4)
    with pytest.raises(ValueError) as error:
        BatchedFlock(1, 9, source)
    needed = float(str(error.value).split("at least ")[1].split(" m")[0])
    BatchedFlock(1, 9, _geojson(tmp_path, goal_radius=needed + 0.01))


@pytest.mark.parametrize("n", [9, 100])
def test_built_in_goals_grow_to_hold_the_flock_with_room(n):
    core = BatchedFlock(1, n, "open")
    robots = 9 if n == 9 else 90
    spacing = goal.flock_spacing(core.config.robot_radius, core.config.neighbour_spacing)
    have = goal.goal_capacity(core.scenario, core.config.robot_radius)
    assert have >= goal.ROOM * goal.packed_area(robots, spacing) - 1e-6
    assert core.goal_radius >= BatchedFlock(1, n, "open", version=0).goal_radius
