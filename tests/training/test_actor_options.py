"""The actor's options: one `actor_options` mapping (`--actor-option KEY=VALUE`), checked
against what the chosen actor reads."""

from __future__ import annotations

import json

import pytest

from flockzoo import cli
from flockzoo.training.config import ACTOR_OPTIONS, RESIDUAL_OPTIONS, TrainConfig


def _parsed(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> TrainConfig:
    """The TrainConfig `flockzoo train ARGV` would run (the run itself replaced)."""
    seen: list[TrainConfig] = []
    monkeypatch.setattr(cli, "_train", lambda config, wiring: seen.append(config) or 0)
    assert cli.main(["train", *argv]) == 0
    (config,) = seen
    return config


def test_the_flag_fills_the_residual_actors_options(monkeypatch):
    argv = ["--actor", "residual", "--actor-option", "scale=0.3",
            "--actor-option", "mirror=true", "--actor-option", "crowd_radius=0.7"]  # fmt: skip
    config = _parsed(argv, monkeypatch)
    assert config.actor_options == {**RESIDUAL_OPTIONS, "scale": 0.3, "mirror": True,
                                    "crowd_radius": 0.7}  # fmt: skip


def test_a_saved_config_holds_every_option_of_its_actor_and_reads_back_equal():
    config = TrainConfig(actor="residual", actor_options={"safety_radius": 0.3})
    saved = json.loads(config.to_json())["actor_options"]
    assert saved == {**RESIDUAL_OPTIONS, "safety_radius": 0.3}
    assert TrainConfig.from_json(config.to_json()) == config
    assert config == TrainConfig(actor="residual", actor_options=saved)
    assert TrainConfig().actor_options == {} == ACTOR_OPTIONS["shared"]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"scale": 3}, r"^actor option scale must be in \(0, 2\], got 3$"),
        ({"scale": 0}, r"^actor option scale must be in \(0, 2\], got 0$"),
        ({"scale": "big"}, r"^actor option scale must be a number, got 'big'$"),
        ({"mirror": "yes"}, r"^actor option mirror must be true or false, got 'yes'$"),
        ({"mirror": 1}, r"^actor option mirror must be true or false, got 1$"),
        ({"safety_radius": -1}, r"^actor option safety_radius must be >= 0, got -1$"),
        ({"crowd_radius": True}, r"^actor option crowd_radius must be a number, got True$"),
        ({"lookahead_weight": 0.5}, r"lookahead_weight > 0 needs env option path_lookahead"),
    ],
)
def test_a_bad_value_names_the_option(options, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(actor="residual", actor_options=options)


def test_an_unknown_option_is_refused_with_the_nearest_name():
    with pytest.raises(ValueError, match=r"unknown actor option\(s\) \['scal'\] \(did you mean "
                       r"'scale' for 'scal'\?\); the residual actor reads scale, "):  # fmt: skip
        TrainConfig(actor="residual", actor_options={"scal": 0.3})
    with pytest.raises(ValueError, match=r"\['nonsense'\]; the shared actor reads none"):
        TrainConfig(actor_options={"nonsense": 1})


@pytest.mark.parametrize("actor", ["shared", "paper"])
def test_options_of_another_actor_are_refused_naming_it(actor):
    with pytest.raises(ValueError, match=rf"\['scale'\] are the residual actor's \(--actor "
                       rf"residual\): the {actor} actor does not read them"):  # fmt: skip
        TrainConfig(actor=actor, agents=9, actor_options={"scale": 0.3})


def test_the_cli_refuses_options_the_actor_does_not_read_in_one_line(capsys):
    assert cli.main(["train", "--actor", "shared", "--actor-option", "scale=0.3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the residual actor's (--actor residual)" in err
    with pytest.raises(SystemExit):  # a malformed KEY=VALUE is a parse error (usage + exit 2)
        cli.main(["train", "--actor", "residual", "--actor-option", "scale"])
    assert "--actor-option expects KEY=VALUE" in capsys.readouterr().err


def test_the_residual_base_reads_the_lookahead_weight():
    config = TrainConfig(actor="residual", actor_options={"lookahead_weight": 0.5},
                         env_options={"path_lookahead": 3.0})  # fmt: skip
    assert config.residual_base().lookahead_weight == 0.5
    assert TrainConfig().residual_base().lookahead_weight == 0.0
