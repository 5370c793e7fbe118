"""The benchmark: tasks are frozen and validated, held-out maps never meet training maps, the
score lies in [0, 1] and reaches 1 only at the bound, and `flockzoo bench` writes its files
and resumes."""

from __future__ import annotations

import csv
import dataclasses
import json

import pytest
import torch

from flockzoo import cli
from flockzoo.bench import TASKS, TaskSpec, get_task, task_names
from flockzoo.bench.tasks import EVAL_SPAWN_START, U_TURN_MAPS, route_ratio, training_maps
from flockzoo.scenarios.procedural import EVAL_SEED_START
from flockzoo.specs import BenchSpec

pytest.importorskip("rliable", reason="the bench-stats extra")


def test_a_task_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        TASKS["open"].n_agents = 25  # type: ignore[misc]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"n_agents": 0}, "n_agents"),
        ({"max_cycles": -1}, "max_cycles"),
        ({"version": 0}, "version"),
        ({"scenario": "no-such-map"}, "scenario"),
        ({"name": "Bad Name"}, "name"),
        ({"env_options": {"not_a_field": 1}}, "env_options"),
        ({"env_options": {"map_seeds": "train"}}, "env_options"),
        ({"eval_maps": (5,)}, "eval_maps"),
        ({"eval_maps": (EVAL_SEED_START, EVAL_SEED_START)}, "eval_maps"),
        ({"train_maps": range(0, EVAL_SEED_START + 10)}, "train_maps"),
        ({"min_route_ratio": 0.5}, "min_route_ratio"),
        ({"spawn_start": 7}, "spawn_start"),
    ],
)
def test_a_bad_task_value_raises_naming_the_field(change, field):
    with pytest.raises(ValueError, match=rf"\.{field} "):
        dataclasses.replace(TASKS["bends"], **change)


def test_a_fixed_map_takes_no_map_seeds():
    with pytest.raises(ValueError, match="eval_maps"):
        dataclasses.replace(TASKS["open"], eval_maps=(EVAL_SEED_START,))


@pytest.mark.parametrize("name", task_names())
def test_held_out_maps_and_spawns_are_disjoint_from_training(name):
    task = TASKS[name]
    assert not set(task.eval_maps) & set(task.train_maps)
    assert all(seed >= EVAL_SEED_START for seed in task.eval_maps)
    assert task.train_maps.stop <= EVAL_SEED_START
    assert task.seeded == bool(task.eval_maps)
    assert task.spawn_seed(0, 0) >= EVAL_SPAWN_START


@pytest.mark.slow
@pytest.mark.parametrize("name", task_names())
def test_every_held_out_map_holds_its_task_population(name):
    from flockzoo.batched import BatchedFlock

    task = TASKS[name]
    kwargs = task.env_kwargs()
    core = BatchedFlock(num_envs=1, scenario_seed=task.maps[0] or 0, **kwargs)
    for seed in task.maps:  # set_scenario validates the map (and fits the goal) for n robots
        if seed is not None:
            core.set_scenario(task.scenario, seed)
        core.reset(seed=task.spawn_seed(0, 0))
        assert core.world.pos.shape == (1, task.n_agents, 2)


def test_the_suite_has_the_ladder():
    for name in ("open", "bends", "u-turn", "bottleneck", "clutter", "large"):
        assert name in TASKS
    assert TASKS["large"].n_agents >= 100
    assert {TASKS[f"generalization-{n}"].n_agents for n in (9, 25, 49)} == {9, 25, 49}
    assert get_task("open") is TASKS["open"]
    with pytest.raises(ValueError, match="unknown benchmark task"):
        get_task("nope")


def test_u_turn_maps_meet_the_route_filter_and_bends_are_not_all_u_turns():
    task = TASKS["u-turn"]
    assert task.eval_maps == U_TURN_MAPS
    assert all(route_ratio(task, seed) >= task.min_route_ratio for seed in task.eval_maps[:3])
    train = training_maps(task, 2)
    assert all(s is not None and s < EVAL_SEED_START for s in train)
    assert all(route_ratio(task, s) >= task.min_route_ratio for s in train)


def test_episodes_are_dealt_round_robin_over_the_maps():
    task = TASKS["bends"]
    plan = task.episode_maps(10)
    assert [c for _, _, c in plan] == [2, 2, 1, 1, 1, 1, 1, 1]
    assert [s for _, s, _ in plan] == list(task.eval_maps)
    assert TASKS["open"].episode_maps(3) == [(0, None, 3)]
    assert [c for _, _, c in task.episode_maps(2)] == [1, 1]


def test_the_next_seed_goes_on_where_the_last_stopped():
    task = TASKS["generalization-9"]
    first, second = task.episode_maps(8, 0), task.episode_maps(8, 1)
    used = {i for i, _, _ in first} | {i for i, _, _ in second}
    assert used == set(range(len(task.eval_maps)))
    assert sum(c for _, _, c in first) == sum(c for _, _, c in second) == 8


def test_generalization_maps_hold_every_kind_within_any_five():
    from flockzoo.scenarios.procedural import KINDS, kind_of

    maps = TASKS["generalization-9"].eval_maps
    kinds = [kind_of(seed) for seed in maps]
    assert sorted(kinds) == sorted(KINDS * 2)
    for start in range(len(maps) - 4):
        assert set(kinds[start : start + 5]) == set(KINDS)


def test_a_policy_may_only_add_interface_options():
    assert TASKS["open"].env_kwargs(path_lookahead=4.0)["path_lookahead"] == 4.0
    with pytest.raises(ValueError, match="would change the task"):
        TASKS["open"].env_kwargs(reward_contact=0.0)


def test_the_score_lies_in_0_1_and_is_1_only_at_the_bound():
    from flockzoo.baselines import make_policy
    from flockzoo.bench import score

    scores = score(
        factory=lambda config, seed: make_policy("field", config, seed),
        tasks=["open"],
        episodes=2,
        seeds=[0],
    )
    records = scores.results[0].episodes
    for r in records:
        assert 0.0 <= r["score"] <= 1.0
        if r["success"]:
            assert r["score"] == pytest.approx(r["time_bound"] / r["navigation_time"])
            assert r["score"] < 1.0  # real flocks are slower than the straight-line bound
    still = score(lambda obs, state: torch.zeros(*obs.shape[:2], 2), ["open"], 1, [0])
    assert still.results[0].episodes[0]["score"] == 0.0  # wild motion never arrives in time
    row = scores.table()[0]
    assert row["score_low"] <= row["score"] <= row["score_high"]


def test_bench_help_lists_its_flags(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["bench", "--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--list", "--policy", "--checkpoint", "--tasks", "--episodes", "--seeds"):
        assert flag in out, flag


def test_bench_list_prints_one_task_per_line(capsys):
    assert cli.main(["bench", "--list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == task_names()


def test_bench_needs_a_policy_and_refuses_task_options(tmp_path, capsys):
    assert cli.main(["bench", "--tasks", "open", "--out", str(tmp_path)]) == 2
    assert "--policy" in capsys.readouterr().err
    args = ["bench", "--policy", "field", "--env-option", "reward_contact=0"]
    args += ["--out", str(tmp_path)]
    assert cli.main(args) == 2
    assert "interface" in capsys.readouterr().err
    with pytest.raises(ValueError, match="seeds"):
        BenchSpec(policy="field", seeds=(1000,))


def test_bench_smoke_run_writes_the_files_and_resumes(tmp_path, capsys, monkeypatch):
    out = tmp_path / "b"
    args = ["bench", "--policy", "field", "--tasks", "open", "--episodes", "2", "--seeds", "0"]
    args += ["--out", str(out), "--no-progress"]
    assert cli.main(args) == 0
    with open(out / "scores.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [r["task"] for r in rows] == ["open", "IQM"]
    assert list(rows[0]) == [
        "task",
        "score",
        "score_low",
        "score_high",
        "success",
        "time_to_goal",
        "time_bound",
        "contacts_per_robot_min",
    ]
    assert 0.0 < float(rows[0]["score"]) < 1.0
    data = json.loads((out / "scores.json").read_text())
    assert len(data["records"]["open"]) == 2 and data["tasks"]["open"]["n_agents"] == 9
    assert (out / "scores.png").stat().st_size > 0
    # a rerun reads the task back instead of running it
    import flockzoo.bench.report as report

    def no_run(*args, **kwargs):
        raise AssertionError("the task was run again")

    monkeypatch.setattr(report, "run_task", no_run)
    assert cli.main(args) == 0
    assert "read back" in capsys.readouterr().out
    # a rerun with other settings into the same folder is refused, not mixed in
    assert cli.main([*args[:6], "3", *args[7:]]) == 2
    assert "episodes" in capsys.readouterr().err


def test_a_task_spec_round_trips_to_json():
    data = json.loads(json.dumps(TASKS["bends"].to_dict()))
    assert data["eval_maps"] == list(TASKS["bends"].eval_maps)
    assert data["train_maps"] == [0, EVAL_SEED_START]
    assert isinstance(TASKS["open"], TaskSpec)


@pytest.mark.slow
def test_a_shipped_policy_is_benched_with_its_own_interface(tmp_path):
    from flockzoo.bench import run_bench

    spec = BenchSpec(checkpoint="pretrained:flock", tasks=("open",), episodes=1, seeds=(0,),
                     out=str(tmp_path), plots=False, progress=False)  # fmt: skip
    report = run_bench(spec)
    data = json.loads((tmp_path / "scores.json").read_text())
    assert data["interface"]["path_lookahead"] == 4.0  # the card's observation
    assert data["source"]["checkpoint"] == "pretrained:flock"
    assert 0.0 <= report.rows[0]["score"] <= 1.0


def test_shipped_references_cover_every_task_and_stay_below_the_bound():
    """Every scripted reference on every task, but boids at searched gains only where searched,
    each inside [0, 1) with the file's episode count."""
    from flockzoo.bench import headroom, load_references

    refs = load_references()
    assert refs["bound"]["score"] == 1.0 and "bench_references.py" in refs["command"]
    assert set(refs["tasks"]) == set(task_names())
    for name in task_names():
        assert refs["tasks"][name] == TASKS[name].to_dict(), f"{name} changed since it was run"
        for label, ref in refs["references"].items():
            if label == "boids_searched" and name not in ref["tasks"]:
                continue  # boids' gains are searched task by task (gain_search.py): not all yet
            row = ref["tasks"][name]
            assert 0.0 <= row["score_low"] <= row["score"] <= row["score_high"] < 1.0, label
            assert len(row["scores"]) == refs["episodes"] * len(refs["seeds"])
        assert 0.0 < headroom(name) <= 1.0


def test_score_intervals_do_not_depend_on_what_ran_before(monkeypatch):
    """The bootstrap behind every interval is seeded (arch, under rliable, draws from numpy's
    global generator), and the caller's global generator state is left as it was."""
    import numpy as np

    pytest.importorskip("rliable")
    from flockzoo.bench import TaskResult, aggregate

    rng = np.random.default_rng(3)
    results = [
        TaskResult(name, [{"score": float(s), "success": 1.0, "navigation_time": 40.0,
                           "time_bound": 36.0, "contact_events_per_robot_minute": 1.0}
                          for s in rng.random(16)])
        for name in ("open", "bends")
    ]  # fmt: skip
    seen = []
    for seed in (0, 1, 2):
        np.random.seed(seed)  # noqa: NPY002 (the legacy global generator is what arch reads)
        before = np.random.get_state()[1].copy()  # noqa: NPY002
        seen.append((results[0].summary(), aggregate(results)))
        assert (np.random.get_state()[1] == before).all()  # noqa: NPY002
    assert seen[0] == seen[1] == seen[2]


def test_a_tasks_config_is_its_env_options_with_a_policys_interface():
    task = get_task("u-turn")
    config = task.config(path_lookahead=4.0)
    assert config.version == task.version and config.path_lookahead == 4.0
    for name, value in task.env_options.items():
        assert getattr(config, name) == value
    with pytest.raises(ValueError, match="would change the task"):
        task.config(n_agents=3)
