"""benchmarks/leaderboard.py without training: its rows pool every seed's episodes as
flockzoo.bench scores them, the per-seed spread is the seeds' own means, a cached run is read
back instead of trained, and --docs rewrites only its marked region."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math

import numpy as np
import pytest

from flockzoo.bench import TaskResult, aggregate, get_task, load_references
from tests.helpers import load_benchmark

pytest.importorskip("rliable", reason="the bench-stats extra")


@pytest.fixture
def board(monkeypatch):
    return load_benchmark("leaderboard", monkeypatch)


def episodes(rng: np.random.Generator, count: int, fail_every: int = 0) -> list[dict]:
    """Synthetic episode records in flockzoo.bench's stored form (null for no arrival)."""
    out = []
    for i in range(count):
        failed = bool(fail_every) and i % fail_every == 0
        bound = float(rng.uniform(30, 40))
        time = None if failed else bound + float(rng.uniform(2, 10))
        out.append({
            "score": 0.0 if failed else bound / time, "success": 0.0 if failed else 1.0,
            "navigation_time": time, "time_bound": bound,
            "contact_events_per_robot_minute": float(rng.uniform(0, 5)),
            "seed": float(i % 2), "map_seed": None,
        })  # fmt: skip
    return out


def cell(task: str, seed: int, records: list[dict], settings: dict) -> dict:
    """One cached (task, seed) as the script writes it."""
    return {
        "recipe": "ddpg", "task": get_task(task).to_dict(), "seed": seed, "run": f"/r/{seed}",
        "settings": settings,
        "train": {"command": "flockzoo train --seed x", "frames": 4000,
                  "robot_steps": 4000 * get_task(task).n_agents, "wall_s": 100.0 + seed},
        "bench": {"command": "flockzoo bench --checkpoint x", "wall_s": 10.0, "records": records},
    }  # fmt: skip


SETTINGS = {"episodes": 8, "seeds": [0, 1]}


def synthetic_cells() -> list[dict]:
    rng = np.random.default_rng(0)
    return [
        cell(task, seed, episodes(rng, 16, fail_every=3 if task == "bends" else 0), SETTINGS)
        for task in ("bends", "open")
        for seed in (2, 0, 1)
    ]


def test_a_row_pools_every_seeds_episodes_as_bench_scores_them(board):
    cells = synthetic_cells()
    rows = {(r["recipe"], r["task"]): r for r in board.board(cells)["rows"]}
    for task in ("open", "bends"):
        mine = sorted((c for c in cells if c["task"]["name"] == task), key=lambda c: c["seed"])
        pooled = TaskResult(
            task, [e for c in mine for e in board.episodes_of(c["bench"]["records"])]
        )
        row = rows["ddpg", task]
        expected = pooled.summary()
        for key in ("score", "success", "time_to_goal", "contacts_per_robot_min"):
            assert row[key] == pytest.approx(expected[key]), key
        for key in ("score_low", "score_high"):  # a bootstrap: equal to within its noise
            assert row[key] == pytest.approx(expected[key], abs=0.01), key
        assert row["episodes"] == 48 and row["seeds"] == [0, 1, 2]
        means = [np.mean([e["score"] for e in c["bench"]["records"]]) for c in mine]
        assert row["seed_scores"] == pytest.approx(means)
        assert (row["seed_score_min"], row["seed_score_max"]) == pytest.approx(
            (min(means), max(means))
        )
        assert row["score_low"] <= row["score"] <= row["score_high"]
        assert row["train_wall_s"] == [100.0, 101.0, 102.0]
    assert rows["ddpg", "bends"]["success"] < 1.0 == rows["ddpg", "open"]["success"]
    assert math.isfinite(rows["ddpg", "bends"]["time_to_goal"])  # failed episodes left out


def test_the_iqm_row_is_bench_s_aggregate_over_the_pooled_tasks(board):
    cells = synthetic_cells()
    rows = board.board(cells)["rows"]
    iqm = rows[-1]
    assert iqm["task"] == "IQM" and iqm["tasks"] == ["open", "bends"]  # suite order
    results = [
        TaskResult(t, [e for c in cells if c["task"]["name"] == t
                       for e in board.episodes_of(c["bench"]["records"])])
        for t in ("open", "bends")
    ]  # fmt: skip
    assert iqm["score"] == pytest.approx(aggregate(results)["score"])


def test_the_table_has_a_row_per_task_the_iqm_and_the_best_scripted(board):
    text = board.markdown(board.board(synthetic_cells()))
    lines = text.splitlines()
    assert len(lines) == 2 + 2 + 1
    assert lines[2].startswith("| ddpg | `open` | 9 | 0 1 2 |")
    best = load_references()["headroom"]["open"]  # references.json's best scripted on open
    assert f"{best['best']} {best['best_score']:.3f}" in lines[2]
    assert "IQM over `open`, `bends`" in lines[-1]


def test_a_cached_run_is_read_back_not_trained(board, tmp_path, monkeypatch):
    task = get_task("open")
    data = synthetic_cells()[3]
    path = tmp_path / "ddpg" / "open" / f"seed{data['seed']}.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(data))

    def no_training(*args, **kwargs):
        raise AssertionError("a cached run was trained again")

    monkeypatch.setattr(board, "train", no_training)
    got = board.cell(board.RECIPES["ddpg"], task, data["seed"], tmp_path, SETTINGS, tmp_path)
    assert got == data
    with pytest.raises(AssertionError, match="trained again"):  # other settings: not reused
        board.cell(board.RECIPES["ddpg"], task, data["seed"], tmp_path,
                   {"episodes": 4, "seeds": [0]}, tmp_path)  # fmt: skip


def test_a_procedural_task_trains_on_its_training_maps_only(board, tmp_path):
    recipe = board.RECIPES["ddpg"]
    bends = recipe.train_args(get_task("bends"), 3, tmp_path)
    assert "map_seeds=train" in bends and bends[bends.index("--seed") + 1] == "3"
    assert bends[bends.index("--scenario") + 1] == "procedural_corridor"
    assert "map_seeds=train" not in recipe.train_args(get_task("open"), 0, tmp_path)
    with pytest.raises(SystemExit, match="route filter"):  # map_seeds='train' cannot filter
        board.check_task(get_task("u-turn"))


def test_docs_rewrites_only_the_marked_region(board, tmp_path):
    page = tmp_path / "page.md"
    before = "# Title\n\ntext\n\n<!-- begin leaderboard: cmd -->\nold table\n\n"
    after = "<!-- end leaderboard -->\n\nmore text\n"
    page.write_text(before + after)
    board.write_region(page, "| new | table |")
    assert page.read_text() == before.replace("old table\n\n", "| new | table |\n\n") + after
    board.write_region(page, "| new | table |")  # idempotent
    assert page.read_text().count("| new | table |") == 1


def test_the_benchmarl_task_is_built_from_the_task_spec(board):
    recipe = board.RECIPES["benchmarl-mappo"]
    spec = dataclasses.replace(get_task("bottleneck"), env_options={"reward_beta": 0.2})
    config = recipe.task_config(spec)
    assert config == {
        "n_agents": 25, "scenario": "procedural_doorways", "max_cycles": spec.max_cycles,
        "reward_offset": 0.0, "reward_scale": 1.0, "gamma": board.GAMMA,
        "env_options": {"version": 1, "reward_beta": 0.2, "map_seeds": "train"},
    }  # fmt: skip
    assert recipe.task_config(get_task("open"))["env_options"] == {"version": 1}  # one map
    if importlib.util.find_spec("benchmarl") is not None:  # BenchMARL's own check of it
        from flockzoo.integrations.benchmarl import FlockzooTaskConfig

        assert (
            FlockzooTaskConfig.from_dict(config).to_dict()["env_options"] == config["env_options"]
        )


def test_the_benchmarl_budget_is_the_ddpg_rows_in_several_iterations(board, tmp_path):
    ddpg = board.RECIPES["ddpg"]
    for name in ("benchmarl-ippo", "benchmarl-mappo", "benchmarl-maddpg", "benchmarl-masac",
                 "benchmarl-iddpg"):  # fmt: skip
        recipe = board.RECIPES[name]
        fields = recipe.overrides(tmp_path)
        assert recipe.frames == fields["max_n_frames"] == ddpg.frames == 4000
        for kind in ("on", "off"):
            assert fields[f"{kind}_policy_n_envs_per_worker"] == 1  # frames = env steps
            assert 4000 // fields[f"{kind}_policy_collected_frames_per_batch"] == 8
        assert fields["on_policy_minibatch_size"] * fields["on_policy_n_minibatch_iters"] == 1500
        assert fields["evaluation"] is False and fields["gamma"] == board.GAMMA
        args = recipe.cell_args(get_task("open"), 3, tmp_path, SETTINGS)
        assert args[:3] == ["--cell", "--recipe", name] and "--frames" not in args
    assert board.benchmarl_recipe("ippo", 200).frames_per_batch == 100  # two iterations


@pytest.mark.slow
def test_a_tiny_benchmarl_cell_runs_in_its_own_process_and_the_board_reads_it(
    board, tmp_path, monkeypatch
):
    if importlib.util.find_spec("benchmarl") is None:
        pytest.skip("BenchMARL is not installed (docs/benchmarl.md)")
    args = ["--recipe", "benchmarl-iddpg", "--tasks", "open", "--seeds", "0", "--episodes", "1",
            "--eval-seeds", "0", "--frames", "200", "--runs", str(tmp_path / "runs"),
            "--cache", str(tmp_path / "cells"), "--out", str(tmp_path / "board.json")]  # fmt: skip
    assert board.main(args) == 0
    data = json.loads((tmp_path / "cells" / "benchmarl-iddpg" / "open" / "seed0.json").read_text())
    assert data["recipe"] == "benchmarl-iddpg" and data["task"] == get_task("open").to_dict()
    assert data["train"]["frames"] == 200 and data["train"]["robot_steps"] == 1800
    assert data["train"]["iterations"] == 2 and data["train"]["wall_s"] > 0
    assert "--frames 200" in data["train"]["command"]
    assert len(data["bench"]["records"]) == 1 and 0.0 <= data["bench"]["records"][0]["score"]
    (row, iqm) = json.loads((tmp_path / "board.json").read_text())["rows"]
    assert (row["recipe"], row["task"], row["seeds"], row["episodes"]) == (
        "benchmarl-iddpg",
        "open",
        [0],
        1,
    )
    assert iqm["task"] == "IQM"

    def no_training(*args, **kwargs):
        raise AssertionError("a cached cell was trained again")

    monkeypatch.setattr(board, "benchmarl_cell", no_training)
    assert board.main(args) == 0  # read back from the cache
    with pytest.raises(AssertionError, match="trained again"):  # another budget: not reused
        board.main([*args[:-8], "--frames", "300", *args[-6:]])


def test_a_selection_of_recipes_writes_its_table_beside_its_runs_not_over_the_full_one(
    board, tmp_path
):
    full = board.OUT / "leaderboard.json"
    before = full.read_bytes()
    args = ["--assemble", "--recipe", "ddpg", "--tasks", "open", "--seeds", "0",
            "--runs", str(tmp_path / "runs"), "--cache", str(tmp_path / "cells")]  # fmt: skip
    assert board.main(args) == 0
    assert json.loads((tmp_path / "runs" / "leaderboard.json").read_text())["rows"] == []
    assert full.read_bytes() == before
