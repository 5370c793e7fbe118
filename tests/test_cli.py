"""The command line generated from the specs: every --help is plain text and exits 0; a
config file (YAML, JSON, a run's own sweep.json / config.json) sets a command's defaults."""

from __future__ import annotations

import gc
import json
import subprocess
import sys

import pytest

from flockzoo import cli
from flockzoo.specs import EvalSpec, RenderSpec, SweepSpec, TuneSpec, load_spec, parse_case
from flockzoo.training.config import TrainConfig

COMMANDS = ["train", "evaluate", "render", "sweep", "tune", "upgrade-run"]


@pytest.mark.parametrize("command", [[], *([c] for c in COMMANDS)], ids=["flockzoo", *COMMANDS])
def test_every_help_exits_0_in_plain_text(command, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main([*command, "--help"])
    assert stop.value.code == 0
    out, err = capsys.readouterr()
    text = out + err
    assert "usage: flockzoo" in text and "Traceback" not in text
    for markup in (":class:", ":func:", ":mod:", ":data:", "``", "`]["):
        assert markup not in text, (command, markup)


def test_train_help_lists_every_config_field(capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    out = capsys.readouterr().out
    for name in ("--agents-mix", "--env-option", "--lr-actor", "--resume", "--config"):
        assert name in out, name


@pytest.mark.parametrize(
    ("command", "spec", "seed_help"),
    [("evaluate", EvalSpec, "scored on episodes it never saw"),
     ("render", RenderSpec, "Seed of the spawn layout (and of the random policy).")],
)  # fmt: skip
def test_evaluate_and_render_help_show_the_shared_fields_with_their_docs(command, spec, seed_help,
                                                                          capsys):  # fmt: skip
    """The policy and episode fields come from one base spec; each command still lists them
    as one-paragraph help, with its own seed default."""
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    out = " ".join(capsys.readouterr().out.replace("│", " ").split())
    for name in ("--checkpoint", "--policy", "--agents", "--scenario", "--max-cycles", "--seed"):
        assert name in out, name
    assert "or pretrained:NAME (a shipped policy, flockzoo.pretrained.names())" in out
    assert seed_help in out and f"(default: {spec().seed})" in out
    assert cli.field_docs(spec)["checkpoint"].startswith("Run folder or checkpoint file")


def test_evaluate_and_render_refuse_a_checkpoint_and_a_policy_together():
    for spec in (EvalSpec, RenderSpec):
        with pytest.raises(ValueError, match=f"{spec.__name__}: give a checkpoint or a policy"):
            spec(checkpoint="runs/x", policy="boids")
        with pytest.raises(ValueError, match=f"{spec.__name__}.max_cycles must be an int >= 1"):
            spec(max_cycles=0)


def test_rollout_is_gone(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["rollout", "--policy", "zero"])
    assert stop.value.code == 2


def test_repeated_and_list_flags_reach_the_spec(tmp_path, capsys):
    out = tmp_path / "sw"
    argv = ["sweep", "--policies", "zero", "--agents", "4", "5", "--seeds", "0",
            "--episodes", "1", "--max-cycles", "5", "--env-option", "reward_beta=0.2",
            "--env-option", "scenario_seed=3", "--no-plots", "--no-media",
            "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    spec = load_spec(SweepSpec, str(out / "sweep.json"))
    assert spec.agents == (4, 5) and spec.policies == ("zero",)
    assert spec.env_options == {"reward_beta": 0.2, "scenario_seed": 3}
    assert spec.plots is False and spec.out == str(out)


def test_a_sweep_replays_from_its_own_sweep_json(tmp_path, capsys):
    first = tmp_path / "a"
    argv = ["sweep", "--policies", "zero", "--agents", "4", "--seeds", "0", "--episodes", "1",
            "--max-cycles", "5", "--no-plots", "--no-media", "--out", str(first)]  # fmt: skip
    assert cli.main(argv) == 0
    again = tmp_path / "b"
    assert cli.main(["sweep", "--config", str(first / "sweep.json"), "--out", str(again)]) == 0
    assert (again / "table.csv").read_text() == (first / "table.csv").read_text()


def test_yaml_config_and_flags_beside_it(tmp_path):
    path = tmp_path / "tune.yaml"
    path.write_text("agents: [9, 16]\ncases: [[corridor, 9]]\nranges:\n  cohesion_weight: [0, 1]\n")
    spec = load_spec(TuneSpec, str(path))
    assert spec.agents == (9, 16) and spec.cases == (("corridor", 9),)
    assert spec.ranges == {"cohesion_weight": (0, 1)}
    assert spec.all_cases == [("open", 9), ("open", 16), ("corridor", 9)]


def test_a_run_config_json_is_a_train_config_file(tmp_path):
    config = TrainConfig(agents=9, agents_mix=(16,), actor_hidden=(8,), critic="grid",
                         env_options={"reward_beta": 0.2})  # fmt: skip
    path = tmp_path / "config.json"
    path.write_text(config.to_json())
    assert load_spec(TrainConfig, str(path)) == config


def test_config_errors_name_the_file_and_the_field(tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"agents": [9], "nonsense": 1}))
    assert cli.main(["sweep", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"--config {path}" in err and "nonsense" in err and err.count("\n") == 1
    assert cli.main(["evaluate", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_bad_flag_values_are_one_line_errors(capsys):
    assert cli.main(["evaluate", "--checkpoint", "x", "--policy", "boids"]) == 2
    assert "a checkpoint or a policy, not both" in capsys.readouterr().err
    assert cli.main(["upgrade-run", "somewhere"]) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a malformed KEY=VALUE is a parse error (usage + exit 2)
        cli.main(["sweep", "--env-option", "novalue"])


def test_parse_case():
    assert parse_case("open:100") == ("open", 100)
    assert parse_case("maps/a:b.geojson:9") == ("maps/a:b.geojson", 9)
    with pytest.raises(ValueError, match="SCENARIO:N"):
        parse_case("open")


def _console(argv: list[str], tmp_path) -> subprocess.CompletedProcess[str]:
    """What the installed `flockzoo` script runs (`sys.exit(cli.console())`) in a fresh
    interpreter that has also registered an exit handler, as another library would: the
    console entry must not skip it."""
    script = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('exit handler ran', flush=True))\n"
        "from flockzoo.cli import console\n"
        f"sys.argv = ['flockzoo', *{argv!r}]\n"
        "sys.exit(console())\n"
    )
    return subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )


def test_console_command_keeps_exit_codes_messages_and_exit_handlers(tmp_path):
    """The `flockzoo` command (`cli.console`) exits with `main`'s code and its one-line error,
    and the process's exit handlers still run after it."""
    failed = _console(["evaluate", "--config", "missing.yaml"], tmp_path)
    assert failed.returncode == 2, failed.stderr
    assert "flockzoo: error:" in failed.stderr and "missing.yaml" in failed.stderr
    assert "exit handler ran" in failed.stdout
    helped = _console(["--help"], tmp_path)
    assert helped.returncode == 0 and "usage: flockzoo" in helped.stdout
    assert "exit handler ran" in helped.stdout


def test_main_leaves_the_callers_garbage_collector_alone(capsys):
    """Only the console entry freezes the collector at its end: `main` called in a
    longer-lived process (this one) leaves every object collectable."""
    before = gc.get_freeze_count()
    assert cli.main(["evaluate", "--config", "missing.yaml"]) == 2
    assert gc.get_freeze_count() == before


def test_a_config_that_is_a_fifo_a_device_or_huge_is_refused_unread(tmp_path, capsys):
    import os

    from flockzoo import specs

    fifo = tmp_path / "config.yaml"
    os.mkfifo(fifo)  # reading it would block forever
    zero = tmp_path / "zero.json"
    zero.symlink_to("/dev/zero")  # reading it would never end
    huge = tmp_path / "huge.json"
    with open(huge, "wb") as handle:
        handle.truncate(specs.MAX_CONFIG_BYTES + 1)
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000)
    for path, why in ((fifo, "not a regular file"), (zero, "not a regular file"),
                      (huge, "MAX_CONFIG_BYTES"), (deep, "not valid")):  # fmt: skip
        for command in ("train", "evaluate"):
            assert cli.main([command, "--config", str(path)]) == 2
            err = capsys.readouterr().err
            assert f"--config {path}" in err and why in err and err.count("\n") == 1


@pytest.mark.parametrize("name", ["train", "evaluate", "render", "sweep", "tune", "bench",
                                  "upgrade-run"])  # fmt: skip
def test_the_flag_check_knows_exactly_the_flags_help_lists(name, capsys):
    """A mistyped flag is refused before tyro parses, so the known set must be tyro's own."""
    import re

    with pytest.raises(SystemExit):
        cli.main([name, "--help"])
    listed = set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*|-h)\b", capsys.readouterr().out))
    listed -= {"--traceback", "--version"}
    assert listed == cli.command_flags(cli._commands()[name])


def test_help_shows_one_default_per_flag_and_plain_metavars(capsys):
    with pytest.raises(SystemExit):
        cli.main(["evaluate", "--help"])
    out = capsys.readouterr().out
    assert "{None}" not in out and "(default: None)" not in out and "(default: )" not in out
    assert "--checkpoint STR" in out and "--config FILE" in out
    text = " ".join(out.replace("│", " ").split())
    assert "else 9). (default" not in text  # the doc states the default: tyro adds none


def test_a_mistyped_flag_is_one_line_with_the_nearest_flag(capsys):
    assert cli.main(["evaluate", "--agnets", "9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--agnets" in err and "did you mean --agents?" in err
    assert cli.main(["train", "--no-progres"]) == 2
    assert "did you mean --no-progress?" in capsys.readouterr().err


def test_version(capsys):
    from flockzoo import __version__

    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"flockzoo {__version__}"
