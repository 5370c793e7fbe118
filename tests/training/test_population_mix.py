"""Training on several population sizes in one run (``TrainConfig.agents_mix``)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import torch

from flockzoo.models import make_local_critic, make_per_robot_critic
from flockzoo.training import TrainConfig, train
from tests.training.interrupt import comparable, train_until_killed

MIX = dict(
    agents=9,
    agents_mix=(4,),
    critic="grid",
    env_options={"per_agent_reward": True},
    epochs=3,
    steps_per_epoch=40,
    update_every=20,
    warmup_steps=20,
    max_cycles=30,
    progress=False,
)


def mixed(tmp_path: Path, name: str) -> TrainConfig:
    return TrainConfig(**{**MIX, "out": str(tmp_path / name)})


@pytest.mark.parametrize("critic", ["grid", "decentralized", "centralized"])
def test_epochs_take_the_sizes_in_turn(tmp_path, critic):
    rows = train(dataclasses.replace(mixed(tmp_path, "mix"), critic=critic)).rows
    assert [r["agents"] for r in rows] == [9, 4, 9]
    for row in rows:
        assert all(math.isfinite(row[k]) for k in ("reward", "q_value", "alignment"))
    assert rows[-1]["updates"] > rows[0]["updates"] > 0


@pytest.mark.slow
def test_resume_of_a_mixed_run_equals_the_uninterrupted_one(tmp_path, monkeypatch):
    config = mixed(tmp_path, "interrupted")
    train_until_killed(config, 1, monkeypatch)  # both sizes have collected by then
    resumed = train(TrainConfig(), resume=config.out)
    reference = train(dataclasses.replace(config, out=str(tmp_path / "reference")))
    assert comparable(resumed.rows) == comparable(reference.rows)


def test_per_robot_critics_serve_any_population_size():
    central, local = make_per_robot_critic(100), make_local_critic(40)
    for n in (4, 9, 100):
        k = math.isqrt(n - 1) + 1
        assert central.module(torch.zeros(2, k, k, 3), torch.zeros(2, n, 2)).shape == (2, n, 1)
        assert local.module(torch.zeros(2, n, 40), torch.zeros(2, n, 2)).shape == (2, n, 1)


def test_local_critic_depends_on_its_own_robot_only():
    critic = make_local_critic(40).module
    obs, action = torch.rand(1, 9, 40), torch.rand(1, 9, 2)
    other = obs.clone()
    other[0, 3] += 1.0  # only robot 3 sees something else
    changed = (critic(obs, action) != critic(other, action)).squeeze(-1)[0]
    assert changed.tolist() == [i == 3 for i in range(9)]


@pytest.mark.parametrize(
    "bad",
    [
        {"agents_mix": (0,)},
        {"agents_mix": (9,), "critic": "team"},
        {"agents_mix": (9,), "critic": "grid", "actor": "paper"},
    ],
)
def test_bad_mix_raises(bad):
    with pytest.raises(ValueError, match="agents_mix"):
        TrainConfig(**bad)
