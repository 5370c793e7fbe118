"""`evaluate` / `render` run the env as configured: the spec's env options, the checkpoint's
observation and action interface, never its training-only reward options."""

from __future__ import annotations

import pytest

from flockzoo import cli
from flockzoo.evaluation.runners import env_args, load_checkpoint_source
from flockzoo.specs import EvalSpec


def test_a_checkpoints_interface_applies_and_its_reward_options_do_not():
    spec = EvalSpec(checkpoint="pretrained:flock")  # trained with reward_contact=100
    args = env_args(spec, load_checkpoint_source(spec))
    assert args["path_lookahead"] == 4.0  # what the actor reads
    assert args["scenario"] == "corridor" and args["n_agents"] == 9  # the card's
    assert "reward_contact" not in args and "per_agent_reward" not in args
    assert args.get("version", 1) == 1  # the env as evaluated: today's default task


def test_env_options_reach_the_env_and_cannot_change_a_checkpoints_interface():
    spec = EvalSpec(checkpoint="pretrained:flock", env_options={"version": 0, "lidar_dropout": 0.1})
    args = env_args(spec, load_checkpoint_source(spec))
    assert args["version"] == 0 and args["lidar_dropout"] == 0.1
    bad = EvalSpec(checkpoint="pretrained:flock", env_options={"path_lookahead": 2.0})
    with pytest.raises(ValueError, match=r"path_lookahead=2\.0 differs from the checkpoint.s 4\.0"):
        env_args(bad, load_checkpoint_source(bad))


def test_lookahead_boids_can_be_evaluated_from_the_command_line(capsys):
    code = cli.main(
        ["evaluate", "--policy", "lookahead_boids", "--env-option", "path_lookahead=4.0",
         "--episodes", "1", "--max-cycles", "20", "--scenario", "corridor"]
    )  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    assert "team reward of flock_v1" in out and "'path_lookahead': 4.0" in out
