"""benchmarks/arrival_headroom.py's lone-robot times: each robot driven alone from its spawn on
the scored round's own map arrives, no sooner than its shortest route at full speed allows
(up to the goal disk's edge) and not much later (the start from rest and the turns only)."""

from __future__ import annotations

import json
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


def test_reuse_bounds_recomputes_the_reference_columns_from_the_last_outputs_bounds(
    headroom, monkeypatch, tmp_path
):
    out = tmp_path / "arrival_headroom.json"
    monkeypatch.setattr(headroom, "OUT", out)
    label, scores = headroom.best_reference("open", headroom.load_references())
    bounds = [
        {"map_seed": math.nan, "centre_bound": 30.0 + i, "arrival_bound": 31.0 + i,
         "solo_time": 32.0 + i, "reference_time": 0.0}
        for i in range(len(scores))
    ]  # fmt: skip
    out.write_text(json.dumps({"command": "the first run", "tasks": [
        {"task": "open", "episodes": bounds}]}))  # fmt: skip
    with pytest.raises(SystemExit, match=r"no bounds for \['bends'\]"):
        headroom.main(["--tasks", "open", "bends", "--reuse-bounds"])
    assert headroom.main(["--tasks", "open", "--reuse-bounds"]) == 0
    data = json.loads(out.read_text())
    assert data["bounds_command"] == "the first run"
    (row,) = data["tasks"]
    assert row["reference"] == label and row["solo_time"] == pytest.approx(32.0 + 7.5)
    times = [b["centre_bound"] / s for b, s in zip(bounds, scores, strict=True)]
    assert [e["reference_time"] for e in row["episodes"]] == pytest.approx(times)
    assert row["solo_gap_mean"] == pytest.approx(sum(times) / 16 - (32.0 + 7.5))
