"""The navigation-time bound: no controller beats it, and it is what its formula says."""

from __future__ import annotations

import dataclasses
import math

import pytest

from flockzoo.baselines import make_policy
from flockzoo.config import FlockConfig
from flockzoo.evaluation import evaluate, navigation_time_bound


@pytest.mark.parametrize("scenario", ["open", "corridor"])
def test_the_fastest_controllers_do_not_beat_the_bound(scenario):
    bound = navigation_time_bound(scenario, 9)
    for name in ("boids", "path"):
        result = evaluate(make_policy(name), n_agents=9, scenario=scenario, episodes=2, seed=0)
        times = [r["navigation_time"] for r in result.records if r["success"]]
        assert times, f"{name} did not reach the goal of {scenario}"
        assert min(times) >= bound - FlockConfig().dt


def test_bound_is_distance_over_top_speed():
    slow = dataclasses.replace(FlockConfig(), max_linear_speed=0.11)
    fast, half = navigation_time_bound("open", 9), navigation_time_bound("open", 9, slow)
    assert math.isclose(half, 2 * fast)
    assert 30.0 < fast < 40.0  # about 8 m to the goal disc at 0.22 m/s
