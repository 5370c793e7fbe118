"""Saved run configs carry a schema; each older schema migrates explicitly to what the run did."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flockzoo.training.config import CONFIG_SCHEMA, TrainConfig

PAPER_N9 = Path(__file__).resolve().parents[2] / "docs" / "runs" / "paper_n9" / "config.json"


def test_written_configs_carry_the_schema_and_round_trip() -> None:
    config = TrainConfig(agents=9, epochs=2, critic="grid")
    data = json.loads(config.to_json())
    assert data["schema"] == CONFIG_SCHEMA
    assert TrainConfig.from_json(config.to_json()) == config


def test_schema_0_without_critic_reads_as_the_team_critic_it_trained() -> None:
    """A config from before the critic option (the paper_n9 run) trained the team critic and
    flock_v0: it must not silently read back as today's default critic and task."""
    data = json.loads(PAPER_N9.read_text())
    assert "schema" not in data and "critic" not in data  # the fixture is what it claims
    config = TrainConfig.from_json(PAPER_N9.read_text())
    assert config.critic == "team"
    assert config.flock_config().version == 0
    assert config.gamma == data["gamma"]


def test_schema_0_with_critic_keeps_it_and_names_the_task() -> None:
    data = json.loads(TrainConfig(agents=9, critic="decentralized").to_json())
    del data["schema"]
    data["critic"] = "local"  # the name of the time
    data["env_options"] = {}  # written before flock_v1: no task version
    config = TrainConfig.from_json(json.dumps(data))
    assert config.critic == "decentralized"
    assert config.flock_config().version == 0


@pytest.mark.parametrize(
    ("old", "new"), [("local", "decentralized"), ("robot", "grid"), ("team", "team")]
)
def test_schema_1_critic_names_read_as_todays(old: str, new: str) -> None:
    """Schema 1 named the decentralized critic "local" and the grid critic "robot"; a run
    saved then loads as the critic it trained, whose weights its checkpoint holds."""
    data = json.loads(TrainConfig(agents=9).to_json())
    data["schema"], data["critic"] = 1, old
    assert TrainConfig.from_json(json.dumps(data)).critic == new


def test_the_old_critic_names_are_refused_in_new_configs_with_the_new_name() -> None:
    with pytest.raises(ValueError, match="'local' is now 'decentralized'"):
        TrainConfig(agents=9, critic="local")


def test_shipped_cards_read_with_todays_critic_names() -> None:
    """The shipped policies' cards were written under schema 1 ("local")."""
    from flockzoo import pretrained
    from flockzoo.training.resolve import source_config

    for name in pretrained.names():
        assert source_config(f"pretrained:{name}").critic in ("decentralized", "grid", "team")


def test_schema_0_with_a_version_keeps_it() -> None:
    """Configs written after flock_v1 but before the schema stamp already name the task."""
    data = json.loads(TrainConfig(agents=9).to_json())
    del data["schema"]
    assert TrainConfig.from_json(json.dumps(data)).flock_config().version == 1


def test_current_schema_does_not_apply_old_defaults() -> None:
    """Under today's schema a missing field is today's default, not a migration."""
    data = json.loads(TrainConfig(agents=9).to_json())
    del data["critic"]
    assert TrainConfig.from_json(json.dumps(data)).critic == TrainConfig().critic


@pytest.mark.parametrize("schema", [CONFIG_SCHEMA + 1, 99])
def test_a_future_schema_is_refused_with_upgrade_advice(schema: int) -> None:
    data = json.loads(TrainConfig(agents=9).to_json())
    data["schema"] = schema
    with pytest.raises(ValueError, match=rf"schema {schema}.*upgrade flockzoo"):
        TrainConfig.from_json(json.dumps(data))


@pytest.mark.parametrize("schema", [-1, 1.5, "1", True, None])
def test_an_invalid_schema_is_refused(schema: object) -> None:
    data = json.loads(TrainConfig(agents=9).to_json())
    data["schema"] = schema
    with pytest.raises(ValueError, match="invalid schema"):
        TrainConfig.from_json(json.dumps(data))


def test_a_config_that_is_not_an_object_is_refused() -> None:
    with pytest.raises(ValueError, match="JSON object"):
        TrainConfig.from_json("[1, 2]")


def test_train_config_file_of_an_old_run_starts_the_run_it_was(tmp_path: Path) -> None:
    """`flockzoo train --config docs/runs/paper_n9/config.json` reads the team critic and
    flock_v0 it trained with; today's saved configs (with their schema) read back equal."""
    from flockzoo.cli import _load_config

    old = _load_config(TrainConfig, str(PAPER_N9))
    assert old.critic == "team" and old.flock_config().version == 0
    saved = TrainConfig(agents=9, critic="grid", epochs=3)
    path = tmp_path / "config.json"
    path.write_text(saved.to_json())
    assert _load_config(TrainConfig, str(path)) == saved


def test_a_hand_written_config_file_is_fields_over_todays_defaults(tmp_path: Path) -> None:
    from flockzoo.cli import _load_config

    path = tmp_path / "mine.yaml"
    path.write_text("agents: 25\nepochs: 2\n")
    config = _load_config(TrainConfig, str(path))
    assert (config.agents, config.epochs) == (25, 2)
    assert config.critic == TrainConfig().critic and config.flock_config().version == 1


def test_a_config_file_from_a_newer_flockzoo_names_the_file(tmp_path: Path) -> None:
    from flockzoo.cli import _load_config

    path = tmp_path / "future.json"
    path.write_text(json.dumps({"schema": CONFIG_SCHEMA + 1, "agents": 9}))
    with pytest.raises(ValueError, match=rf"--config {path}.*upgrade flockzoo"):
        _load_config(TrainConfig, str(path))
