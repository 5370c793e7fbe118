"""benchmarks/arrival_headroom.py's lone-robot times: each robot driven alone from its spawn on
the scored round's own map arrives, no sooner than its shortest route at full speed allows
(up to the goal disk's edge) and not much later (the start from rest and the turns only)."""

from __future__ import annotations

import math

import pytest
import torch

from flockzoo.bench import get_task
from flockzoo.bench.scoring import scored_rounds
from tests.helpers import load_benchmark


@pytest.fixture
def headroom(monkeypatch):
    return load_benchmark("arrival_headroom", monkeypatch)


@pytest.mark.parametrize("name", ["bends", "open"])
def test_a_lone_robot_arrives_between_its_route_at_full_speed_and_a_few_seconds_later(
    headroom, name
):
    task = get_task(name)
    core, _, _, count, spawn = next(iter(scored_rounds(task, 1, (0,))))
    core.reset(seed=spawn)
    distance, _ = core.sample_field(core.world.pos.double())
    route = distance[:count] / core.config.max_linear_speed  # (count, n)
    alone = headroom.solo_times(task, core, count)
    assert alone.shape == (count, task.n_agents)
    assert torch.isfinite(alone).all()
    slack = core.config.dt + 0.2  # the goal disk's edge against D's goal region, one step
    assert (alone >= route - slack).all()
    assert (alone <= route + 3.0).all(), (alone - route).max()


def test_the_rows_hold_the_solo_time_of_the_needed_robot(headroom):
    task = get_task("bends")
    rows = headroom.arrival_bounds(task, (0,), 2)
    assert len(rows) == 2
    for row in rows:
        assert math.isfinite(row["solo_time"])
        assert row["arrival_bound"] - 0.3 <= row["solo_time"] <= row["arrival_bound"] + 3.0
