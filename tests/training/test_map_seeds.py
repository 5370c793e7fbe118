"""Training on a fresh map per episode (`--env-option map_seeds=train`)."""

from __future__ import annotations

import dataclasses

import pytest

from flockzoo.evaluation import episodes
from flockzoo.scenarios.procedural import EVAL_SEED_START
from flockzoo.training import TrainConfig, train
from flockzoo.training import loop as training_loop
from tests.training.interrupt import comparable, train_until_killed
from tests.training.tiny import tiny

MAPS = dict(scenario="procedural", env_options={"map_seeds": "train"})


def test_a_run_collects_on_fresh_training_maps_and_is_scored_on_held_out_ones(
    tmp_path, monkeypatch
):
    seen = {"collected": [], "evaluated": []}
    next_batch, evaluate = training_loop.Population.next_batch, episodes.evaluate

    def batch(self):
        out = next_batch(self)
        seen["collected"].append(self.local_env.core.scenario_seed)
        return out

    def spy(policy, n_agents, scenario, **kwargs):
        result = evaluate(policy, n_agents=n_agents, scenario=scenario, **kwargs)
        seen["evaluated"].append(kwargs["map_seeds"])
        return result

    monkeypatch.setattr(training_loop.Population, "next_batch", batch)
    monkeypatch.setattr(episodes, "evaluate", spy)
    # episodes of 10 steps, batches of 20: every batch ends on another map
    config = tiny(tmp_path, "maps", max_cycles=10, epochs=1, **MAPS)
    train(config)
    collected = seen["collected"]
    assert len(set(collected)) == len(collected) >= 2
    assert all(s < EVAL_SEED_START for s in collected)
    assert seen["evaluated"] == ["held_out"]


def test_checkpoints_are_scored_on_held_out_maps():
    config = TrainConfig(**MAPS)
    assert config.flock_options()["map_seeds"] == "train"
    assert config.eval_flock_options()["map_seeds"] == "held_out"
    fixed = TrainConfig(scenario="procedural")
    assert fixed.eval_flock_options() == fixed.flock_options()


@pytest.mark.parametrize(("overrides", "message"), [
    ({"num_envs": 2}, r"map_seeds='train' needs num_envs = 1 \(got 2\)"),
    ({"scenario": "open"}, r"none of \['open'\] has seeds"),
    ({"scenario": "open", "scenario_mix": ("corridor",)}, r"none of \['open', 'corridor'\]"),
])  # fmt: skip
def test_a_run_that_cannot_draw_maps_per_episode_is_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**{**MAPS, **overrides})


def test_in_a_mix_only_the_seeded_scenarios_draw_fresh_maps(tmp_path, monkeypatch):
    """corridor (one map) + procedural with map_seeds "train": the procedural population
    collects on fresh maps and is scored on held-out ones, the corridor runs as it is."""
    config = TrainConfig(**MAPS, scenario_mix=("corridor",))
    assert config.for_population(9, "procedural").flock_options()["map_seeds"] == "train"
    assert "map_seeds" not in config.for_population(9, "corridor").flock_options()
    seen = []
    evaluate = episodes.evaluate

    def spy(policy, n_agents, scenario, **kwargs):
        seen.append((scenario, kwargs.get("map_seeds")))
        return evaluate(policy, n_agents=n_agents, scenario=scenario, **kwargs)

    monkeypatch.setattr(episodes, "evaluate", spy)
    run = tiny(tmp_path, "mix", max_cycles=10, epochs=2, scenario_mix=("corridor",), **MAPS)
    train(run)
    assert seen == [("procedural", "held_out"), ("corridor", None)] * 2


def test_a_checkpoint_trained_on_fresh_maps_evaluates_on_a_fixed_map():
    from flockzoo.evaluation.runners import env_args
    from flockzoo.specs import EvalSpec

    loaded = (TrainConfig(**MAPS), None)
    assert env_args(EvalSpec(scenario="open"), loaded)["scenario"] == "open"
    assert "map_seeds" not in env_args(EvalSpec(scenario="open"), loaded)
    assert env_args(EvalSpec(), loaded)["map_seeds"] == "held_out"


@pytest.mark.slow
def test_resume_of_a_run_on_fresh_maps_equals_the_uninterrupted_one(tmp_path, monkeypatch):
    config = tiny(tmp_path, "interrupted", epochs=3, max_cycles=15, **MAPS)
    train_until_killed(config, 1, monkeypatch)
    resumed = train(TrainConfig(), resume=config.out)
    reference = train(dataclasses.replace(config, out=str(tmp_path / "reference")))
    assert comparable(resumed.rows) == comparable(reference.rows)
