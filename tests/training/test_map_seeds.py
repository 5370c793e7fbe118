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
    ({"scenario_mix": ("open",)}, r"scenario\(s\) \['open'\] have no seeds"),
])  # fmt: skip
def test_a_run_that_cannot_draw_maps_per_episode_is_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**MAPS, **overrides)


@pytest.mark.slow
def test_resume_of_a_run_on_fresh_maps_equals_the_uninterrupted_one(tmp_path, monkeypatch):
    config = tiny(tmp_path, "interrupted", epochs=3, max_cycles=15, **MAPS)
    train_until_killed(config, 1, monkeypatch)
    resumed = train(TrainConfig(), resume=config.out)
    reference = train(dataclasses.replace(config, out=str(tmp_path / "reference")))
    assert comparable(resumed.rows) == comparable(reference.rows)
