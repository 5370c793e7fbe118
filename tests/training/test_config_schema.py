"""Saved run configs carry a schema; each older schema migrates explicitly to what the run did."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flockzoo import cli
from flockzoo.training.config import CONFIG_SCHEMA, RESIDUAL_OPTIONS, TrainConfig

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
    assert config.algorithm == "ddpg"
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


@pytest.mark.parametrize("schema", [0, 1, 2, 3])
def test_configs_before_schema_4_without_an_algorithm_ran_ddpg(schema: int) -> None:
    """DDPG with the actor at lr 3e-4 was the default up to schema 3: a saved run that does not
    name them resumes and re-trains as the run it was, not as today's TD3 at 1e-4."""
    data = json.loads(TrainConfig(agents=9, env_options={"version": 1}).to_json())
    del data["algorithm"], data["lr_actor"]
    data["schema"] = schema
    if schema < 3:
        del data["actor_options"]
    loaded = TrainConfig.from_json(json.dumps(data))
    assert (loaded.algorithm, loaded.lr_actor) == ("ddpg", 3e-4)
    assert (TrainConfig().algorithm, TrainConfig().lr_actor) == ("td3", 1e-4)


def test_a_schema_3_config_naming_td3_keeps_it() -> None:
    data = json.loads(TrainConfig(agents=9, algorithm="td3").to_json())
    data["schema"] = 3
    assert TrainConfig.from_json(json.dumps(data)).algorithm == "td3"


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


RESIDUAL_FIELDS = {"residual_scale": 0.3, "residual_safety_radius": 0.3,
                   "residual_crowd_radius": 0.7, "residual_mirror": True,
                   "residual_lookahead_weight": 0.5}  # fmt: skip
"""Schema <= 2's fields of the residual actor, as the `flock` run set them."""


def _schema_2(**fields: object) -> dict[str, object]:
    """A config as schema 2 wrote it: every field, the residual actor's as fields of their own."""
    data = json.loads(TrainConfig(agents=9).to_json())
    del data["actor_options"], data["algorithm"]
    data["lr_actor"] = 3e-4
    data.update({"schema": 2, "residual_scale": 0.5, "residual_safety_radius": 0.0,
                 "residual_crowd_radius": 0.0, "residual_mirror": False,
                 "residual_lookahead_weight": 0.0}, **fields)  # fmt: skip
    return data


@pytest.mark.parametrize("schema", [0, 1, 2])
def test_the_residual_fields_of_schemas_before_3_become_actor_options(schema: int) -> None:
    data = _schema_2(actor="residual", env_options={"version": 1, "path_lookahead": 4.0},
                     **RESIDUAL_FIELDS)  # fmt: skip
    if schema:
        data["schema"] = schema
    else:
        del data["schema"]
    config = TrainConfig.from_json(json.dumps(data))
    assert config.actor_options == {name.removeprefix("residual_"): value
                                    for name, value in RESIDUAL_FIELDS.items()}  # fmt: skip
    assert config.residual_base().lookahead_weight == 0.5


def test_a_residual_field_a_config_does_not_name_is_the_default() -> None:
    """Configs written before an option existed (res5 predates the crowd gate, the mirror and
    the lookahead) ran the actor without it, which is the option's default."""
    data = _schema_2(actor="residual", residual_scale=0.3)
    for name in ("residual_crowd_radius", "residual_mirror", "residual_lookahead_weight"):
        del data[name]
    options = TrainConfig.from_json(json.dumps(data)).actor_options
    assert options == {"scale": 0.3, "safety_radius": 0.0, "crowd_radius": 0.0,
                       "mirror": False, "lookahead_weight": 0.0}  # fmt: skip


def test_the_residual_fields_of_another_actor_are_dropped() -> None:
    """Every schema-2 config names the five fields; the shared and paper actors never read
    them, so they are dropped, whatever they held."""
    data = _schema_2(actor="shared", residual_scale=0.3)
    config = TrainConfig.from_json(json.dumps(data))
    assert config.actor_options == {}
    assert not any(key.startswith("residual_") for key in json.loads(config.to_json()))


RUN_CONFIGS = sorted((PAPER_N9.parents[1]).rglob("config.json"))


@pytest.mark.parametrize("path", RUN_CONFIGS, ids=lambda p: str(p.parent.name))
def test_every_saved_run_config_in_the_docs_loads(path: Path) -> None:
    data = json.loads(path.read_text())
    config = TrainConfig.load(path)
    assert config.actor == data.get("actor", "shared")
    for name, option in {f"residual_{k}": k for k in RESIDUAL_OPTIONS}.items():
        if config.actor == "residual" and name in data:
            assert config.actor_options[option] == data[name], (path, name)


def test_the_shipped_residual_cards_load_with_their_residual_settings() -> None:
    from flockzoo.training.resolve import source_config

    flock = source_config("pretrained:flock")
    assert flock.actor == "residual"
    assert flock.actor_options == {"scale": 0.3, "safety_radius": 0.3, "crowd_radius": 0.7,
                                   "mirror": True, "lookahead_weight": 0.5}  # fmt: skip
    for name in ("flock_residual", "flock_residual_gated"):
        options = source_config(f"pretrained:{name}").actor_options
        assert (options["scale"], options["safety_radius"]) == (0.3, 0.3)
        assert (options["crowd_radius"], options["mirror"]) == (0.0, False)  # gated at export


def test_a_shipped_residual_card_builds_the_actor_it_ships() -> None:
    """The actor its migrated run config builds is the card's network, options and all, but
    for a crowd gate the card records as set at export rather than trained."""
    from flockzoo import pretrained
    from flockzoo.training import builders
    from flockzoo.training.resolve import source_config

    for name in pretrained.names():
        info = pretrained.card(name)
        if info["actor"]["type"] != "residual":
            continue
        built = builders.make_actor(source_config(f"pretrained:{name}"), info["actor"]["obs_dim"])
        shipped = pretrained.build_net(info).describe()
        if info["training"].get("crowd_radius_set_at_export") is not None:
            shipped["crowd_radius"] = 0.0
        assert built.module.describe() == shipped, name


def test_the_shipped_cards_commands_run_their_configs_actor(monkeypatch) -> None:
    """Each card's training.command is today's flags (`--actor-option scale=0.3`, not schema
    2's `--residual-scale 0.3`) and parses to the card's actor and actor options, task version
    algorithm and actor learning rate (DDPG, flock_v0 and 3e-4 were defaults when the shipped
    policies were trained, and are not now)."""
    from flockzoo import pretrained
    from flockzoo.training.resolve import source_config

    seen: list[TrainConfig] = []
    monkeypatch.setattr(cli, "_train", lambda config, wiring: seen.append(config) or 0)
    for name in pretrained.names():
        command = pretrained.card(name)["training"]["command"].split()
        assert command[:2] == ["flockzoo", "train"], name
        assert cli.main(command[1:]) == 0, name
        card = source_config(f"pretrained:{name}")
        assert (seen[-1].actor, seen[-1].actor_options) == (card.actor, card.actor_options), name
        assert seen[-1].algorithm == card.algorithm == "ddpg", name
        assert seen[-1].lr_actor == card.lr_actor, name
        assert seen[-1].env_options.get("version") == card.env_options["version"], name
