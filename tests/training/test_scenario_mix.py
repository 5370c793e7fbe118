"""Training on several scenarios in one run (``TrainConfig.scenario_mix``)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from flockzoo import cli
from flockzoo.evaluation import episodes
from flockzoo.training import TrainConfig, train
from flockzoo.training import loop as training_loop
from flockzoo.training.checkpoint import load_run_config
from flockzoo.training.populations import Population
from tests.training.interrupt import comparable, train_until_killed
from tests.training.tiny import tiny

LOCAL = dict(critic="decentralized", env_options={"per_agent_reward": True})


@pytest.fixture
def watched(monkeypatch):
    """What a run collects from and evaluates on, and its trainer (for its buffers)."""
    seen = {"batches": [], "evaluated": [], "trainers": []}
    next_batch, evaluate = Population.next_batch, episodes.evaluate
    init = training_loop._Trainer.__init__

    def batch(self):
        seen["batches"].append((self.scenario, self.agents))
        return next_batch(self)

    def spy(policy, n_agents, scenario, **kwargs):
        seen["evaluated"].append((scenario, n_agents))
        seen.setdefault("scenario_seeds", []).append(kwargs.get("scenario_seed"))
        return evaluate(policy, n_agents=n_agents, scenario=scenario, **kwargs)

    def keep(self, *args, **kwargs):
        init(self, *args, **kwargs)
        seen["trainers"].append(self)

    monkeypatch.setattr(Population, "next_batch", batch)
    monkeypatch.setattr(episodes, "evaluate", spy)
    monkeypatch.setattr(training_loop._Trainer, "__init__", keep)
    return seen


@pytest.mark.slow
def test_epochs_take_the_scenarios_in_turn_and_every_buffer_fills(tmp_path, watched):
    config = tiny(tmp_path, "maps", epochs=4, scenario_mix=("corridor", "procedural"),
                  eval_every=2, **LOCAL)  # fmt: skip
    rows = train(config).rows
    per_epoch = config.derived.batches_per_epoch
    epochs = watched["batches"][::per_epoch]
    assert [s for s, _ in epochs] == ["open", "corridor", "procedural", "open"]
    assert watched["batches"] == [e for e in epochs for _ in range(per_epoch)]
    (trainer,) = watched["trainers"]
    lengths = {p.scenario: len(p.buffer) for p in trainer.populations}
    worlds_steps = config.steps_per_epoch * config.derived.worlds
    assert lengths == {"open": 2 * worlds_steps, "corridor": worlds_steps,
                       "procedural": worlds_steps}  # fmt: skip
    # every evaluation row (epochs 1 and 3) covers all three maps
    assert watched["evaluated"] == [("open", 9), ("corridor", 9), ("procedural", 9)] * 2
    assert [0.0 <= r["eval_success"] <= 1.0 for r in rows] == [False, True, False, True]
    assert all(math.isfinite(r["q_value"]) for r in rows)
    assert rows[-1]["updates"] > rows[0]["updates"] > 0


def test_scenarios_cross_the_population_sizes(tmp_path, watched):
    # the env's scenario_seed (one procedural map per run) reaches the evaluation too
    config = tiny(tmp_path, "cross", epochs=1, agents=4, agents_mix=(9,), critic="decentralized",
                  scenario_mix=("procedural",),
                  env_options={"per_agent_reward": True, "scenario_seed": 7})  # fmt: skip
    pairs = (("open", 4), ("procedural", 4), ("open", 9), ("procedural", 9))
    assert config.populations == pairs
    train(config)
    assert watched["evaluated"] == list(pairs) and watched["scenario_seeds"] == [7] * 4
    assert set(watched["batches"]) == {("open", 4)}  # one epoch: the first population only
    best = (tmp_path / "cross" / "best.json").read_text()
    assert '"procedural"' in best and '"population_sizes"' in best


def test_the_paper_system_trains_across_maps(tmp_path):
    # the CNN actor and team critic are sized for one n, not for one map: the state grid
    # normalises positions by the scenario's bounds
    config = tiny(tmp_path, "paper", epochs=2, actor="paper", critic="team",
                  scenario_mix=("doorway",), eval_every=0)  # fmt: skip
    rows = train(config).rows
    assert len(rows) == 2 and all(math.isfinite(r["q_value"]) for r in rows)


@pytest.mark.slow
def test_resume_of_a_run_across_maps_equals_the_uninterrupted_one(tmp_path, monkeypatch):
    config = tiny(tmp_path, "interrupted", epochs=3, scenario_mix=("corridor",), **LOCAL)
    train_until_killed(config, 1, monkeypatch)  # both maps have collected by then
    resumed = train(TrainConfig(), resume=config.out)
    reference = train(dataclasses.replace(config, out=str(tmp_path / "reference")))
    assert comparable(resumed.rows) == comparable(reference.rows)


def test_the_cli_flag_reaches_the_run(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    assert "--scenario-mix" in capsys.readouterr().out
    out = tmp_path / "cli"
    argv = ["train", "--agents", "9", "--epochs", "1", "--steps-per-epoch", "20",
            "--update-every", "20", "--warmup-steps", "20", "--max-cycles", "20",
            "--eval-every", "0", "--no-progress", "--scenario", "open",
            "--scenario-mix", "corridor", "doorway", "procedural", "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    saved = load_run_config(out)
    assert saved.scenarios == ("open", "corridor", "doorway", "procedural")
    assert TrainConfig.from_json(saved.to_json()) == saved


@pytest.mark.parametrize(
    "bad",
    [
        {"scenario_mix": "corridor"},
        {"scenario_mix": ("",)},
        {"scenario_mix": (3,)},
        {"scenario_mix": ("corridor",), "ray_address": "local"},
    ],
)
def test_bad_scenario_mix_raises(bad):
    with pytest.raises(ValueError, match="scenario_mix"):
        TrainConfig(**bad)


def test_an_unknown_scenario_in_the_mix_is_named(tmp_path):
    with pytest.raises((ValueError, KeyError), match="nowhere"):
        train(tiny(tmp_path, "bad", scenario_mix=("nowhere",), **LOCAL))
