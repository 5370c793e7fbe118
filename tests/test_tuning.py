"""The boids parameter search: the objective's arithmetic, the search space, a tiny search
and comparison in seconds, and ``flockzoo tune`` writing its folder."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import torch

from flockzoo import cli
from flockzoo.baselines import BoidsParams
from flockzoo.evaluation.tuning import (
    COST,
    DEFAULT_LABEL,
    OVERALL_LABEL,
    TUNED_LABEL,
    Objective,
    SearchSpace,
    compare,
    suite_summary,
    tune_boids,
)

torch.set_num_threads(1)

TINY = {"seeds": (0,), "episodes_per_seed": 1, "max_cycles": 30, "progress": False}


def test_objective_ranks_success_then_time_then_contacts():
    obj = Objective(failure_time=200.0, collision_weight=1.0)
    fast = {"success_rate": 1.0, "navigation_time": 36.0, "collisions_per_robot_minute": 0.0}
    bumpy = {**fast, "collisions_per_robot_minute": 5.0}
    half = {"success_rate": 0.5, "navigation_time": 40.0, "collisions_per_robot_minute": 0.0}
    none = {"success_rate": 0.0, "navigation_time": math.nan, "collisions_per_robot_minute": 2.0}
    assert obj.cost(fast) == 36.0
    assert obj.cost(bumpy) == 41.0
    assert obj.cost(half) == pytest.approx(0.5 * 40 + 0.5 * 200)
    assert obj.cost(none) == 202.0  # NaN time of a seed with no success is not propagated
    with pytest.raises(ValueError):
        Objective(failure_time=0.0)
    with pytest.raises(ValueError):
        Objective(collision_weight=-1.0)


def test_search_space_samples_defaults_first_within_ranges():
    space = SearchSpace({"cohesion_weight": (0.0, 2.0), "separation_radius": (0.2, 0.4)})
    a, b = space.sample(6, seed=3), space.sample(6, seed=3)
    assert a == b and a[0] == BoidsParams() and len(set(a)) == 6
    for p in a[1:]:
        assert 0.0 <= p.cohesion_weight <= 2.0 and 0.2 <= p.separation_radius <= 0.4
        assert p.path_weight == BoidsParams().path_weight  # not searched: default kept
    assert space.position(BoidsParams(cohesion_weight=0.5))["cohesion_weight"] == 0.25
    with pytest.raises(ValueError, match="unknown BoidsParams"):
        SearchSpace({"cohesion": (0.0, 1.0)})
    with pytest.raises(ValueError, match="low <= high"):
        SearchSpace({"cohesion_weight": (1.0, 0.0)})
    with pytest.raises(ValueError):
        SearchSpace({"separation_radius": (0.0, 1.0)})  # a radius of 0 is not a valid setting


@pytest.fixture(scope="module")
def result():
    start = time.perf_counter()
    out = tune_boids([("open", 9), ("corridor", 9)], candidates=3, **TINY)
    assert time.perf_counter() - start < 30, "a tiny search must take seconds"
    return out


def test_tiny_search_is_well_formed(result):
    assert result.cases == [("open", 9), ("corridor", 9)]
    assert result.costs.shape == (3, 2) and np.isfinite(result.costs).all()
    assert result.candidates[0] == BoidsParams()
    assert len(result.table) == 6 and COST in result.table.columns
    # 30 steps reach no goal: every episode costs failure_time plus its contacts
    assert (result.costs >= result.objective.failure_time).all()
    best = result.best_per_case()
    assert best == [int(np.argmin(result.costs[:, k])) for k in range(2)]
    assert result.best_overall() == int(np.argmin(result.costs.mean(axis=1)))
    for i in range(3):
        assert (result.regret(i) >= 0).all()
    assert all(result.regret(b)[k] == 0 for k, b in enumerate(best))
    assert all(1 <= c <= 3 for c in result.near_best(1.0))
    text = result.best_markdown()
    table_lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    assert len(table_lines) == 2 + 2 + 2  # head, separator, 2 cases, defaults, best overall


def test_compare_uses_fresh_seeds_and_keeps_labels(result):
    table = compare(result, {"zero": "zero"}, seeds=(5, 6), episodes_per_seed=1, progress=False)
    labels = [DEFAULT_LABEL, OVERALL_LABEL, TUNED_LABEL, "zero"]
    assert [(r["policy"], r["scenario"]) for r in table.rows] == [
        (p, s) for s in ("open", "corridor") for p in labels
    ]
    assert all(r["seeds"] == 2 and math.isfinite(r[f"{COST}_ci95"]) for r in table.rows)
    assert {r["policy"] for r in suite_summary(table)} == set(labels)
    with pytest.raises(ValueError, match="overlap"):
        compare(result, seeds=(0,), progress=False)
    with pytest.raises(ValueError, match="reserved"):
        compare(result, {TUNED_LABEL: "zero"}, seeds=(5,), progress=False)


def test_cli_tune_writes_its_folder(tmp_path):
    out = tmp_path / "tune"
    argv = ["tune", "--scenarios", "open", "--agents", "9", "--case", "corridor:9",
            "--candidates", "2", "--seeds", "0", "--confirm-seeds", "1", "--episodes", "1",
            "--max-cycles", "20", "--range", "cohesion_weight=0,1", "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    for name in ("best.md", "best.csv", "candidates.csv", "search.csv", "table.md", "suite.md"):
        assert (out / name).is_file(), name
    assert (out / "plots" / "best_params.png").is_file()
    meta = json.loads((out / "tune.json").read_text())
    assert meta["cases"] == [["open", 9], ["corridor", 9]]
    assert meta["ranges"]["cohesion_weight"] == [0.0, 1.0]
    assert cli.main(["tune", "--range", "nonsense=0,1", "--out", str(out)]) == 2
