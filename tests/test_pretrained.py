"""Pretrained policies: shipped files, cards, the torch-only loader, ``pretrained:NAME`` sources."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from flockzoo import cli, pretrained
from flockzoo.pretrained import CARD_FIELDS, PretrainedError

NAME = "flock_n9"
REPO = Path(__file__).resolve().parents[1]


def copy_policy(tmp_path: Path, name: str = NAME) -> Path:
    """The shipped policy's two files in a folder of their own (to damage them safely)."""
    folder = tmp_path / "zoo"
    folder.mkdir()
    for suffix in (".npz", ".json"):
        shutil.copy(Path(str(pretrained._folder(None))) / f"{name}{suffix}", folder)
    return folder


def test_names_lists_the_shipped_policies():
    assert NAME in pretrained.names()
    assert pretrained.names() == sorted(pretrained.names())


@pytest.mark.parametrize("name", pretrained.names())
def test_every_card_says_what_it_is_how_it_was_trained_and_what_it_scored(name):
    info = pretrained.card(name)
    assert set(CARD_FIELDS) <= info.keys() and info["name"] == name
    actor = info["actor"]
    assert actor["type"] in pretrained.ACTOR_TYPES
    assert {"action_dim", "action_frame", "lidar_beams"} <= actor.keys()
    if actor["type"] == "shared":
        assert actor["output"] == "tanh" and {"hidden", "obs_dim"} <= actor.keys()
        assert actor["obs_dim"] == actor["lidar_beams"] + 4
    elif actor["type"] == "residual":  # the tuned boids plus a bounded correction, any n
        assert {"hidden", "obs_dim", "scale", "base", "sensing"} <= actor.keys()
        ahead = info["env"]["env_options"].get("path_lookahead", 0) > 0  # 2 more values
        assert actor["sensing"].get("lookahead", False) == ahead
        assert actor["obs_dim"] == actor["lidar_beams"] + (6 if ahead else 4)
    else:  # the paper's centralized actor: one population, read from the state grid
        assert actor["grid_side"] ** 2 == actor["n_agents"] == info["env"]["agents"]
        assert actor["in_channels"] in (3, 4)
        assert {row["agents"] for row in info["metrics"]} == {actor["n_agents"]}
    assert info["training"]["command"].startswith("flockzoo train ")
    assert {"agents", "scenario", "env_options"} <= info["env"].keys()
    assert info["training"]["config"]["env_options"] == info["env"]["env_options"]
    file = Path(str(pretrained._folder(None))) / info["weights"]["file"]
    assert hashlib.sha256(file.read_bytes()).hexdigest() == info["weights"]["sha256"]
    assert info["metrics"], "a shipped policy reports what it scored"
    for row in info["metrics"]:
        assert row["command"].startswith(f"flockzoo evaluate --checkpoint pretrained:{name} ")
        assert f"--agents {row['agents']} " in row["command"]
        assert f"--seed {row['seed']} " in row["command"]
        for key in ("success_rate", "navigation_time", "collisions_per_robot_minute", "reward"):
            assert {"mean", "ci95", "episodes"} <= row[key].keys(), key


def test_flock_n9_card_records_its_run():
    info = pretrained.card(NAME)
    command = info["training"]["command"]
    for flag in ("--agents 9", "--critic decentralized", "--env-option per_agent_reward=true",
                 "--epochs 6", "--seed 7"):  # fmt: skip
        assert flag in command
    assert info["env"]["env_options"] == {"per_agent_reward": True}
    assert info["actor"]["hidden"] == [256, 256]
    assert {row["agents"] for row in info["metrics"]} >= {9, 25, 100}


def test_weights_are_plain_float32_arrays_read_without_pickle(monkeypatch):
    info = pretrained.card(NAME)
    file = Path(str(pretrained._folder(None))) / info["weights"]["file"]
    with np.load(file, allow_pickle=False) as archive:
        assert all(archive[k].dtype == np.dtype("<f4") for k in archive.files)

    def refuse(*args, **kwargs):
        raise AssertionError("pretrained loading unpickled something")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)
    policy = pretrained.load(NAME)
    assert policy(np.zeros((9, info["actor"]["obs_dim"]), np.float32)).shape == (9, 2)


def test_an_object_array_is_refused_even_with_a_matching_checksum(tmp_path):
    folder = copy_policy(tmp_path)
    weights = folder / f"{NAME}.npz"
    arrays = dict(np.load(weights, allow_pickle=False))
    arrays["mlp.0.weight"] = np.array([object()], dtype=object)
    np.savez(weights, **arrays)
    card = json.loads((folder / f"{NAME}.json").read_text())
    card["weights"]["sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    (folder / f"{NAME}.json").write_text(json.dumps(card))
    with pytest.raises(PretrainedError, match=str(weights)):
        pretrained.load(NAME, folder)


def test_a_corrupted_weights_file_fails_naming_it(tmp_path):
    folder = copy_policy(tmp_path)
    weights = folder / f"{NAME}.npz"
    raw = bytearray(weights.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    weights.write_bytes(bytes(raw))
    with pytest.raises(PretrainedError, match="SHA-256") as caught:
        pretrained.load(NAME, folder)
    assert str(weights) in str(caught.value)


def test_nan_weights_are_refused_naming_the_weights_file(tmp_path):
    import hashlib
    import io

    folder = copy_policy(tmp_path)
    weights = folder / f"{NAME}.npz"
    with np.load(weights) as archive:
        arrays = {key: archive[key] for key in archive.files}
    first = next(iter(arrays))
    arrays[first] = np.full_like(arrays[first], np.nan)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    weights.write_bytes(buffer.getvalue())
    card_path = folder / f"{NAME}.json"
    card = json.loads(card_path.read_text())
    card["weights"]["sha256"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    card_path.write_text(json.dumps(card))
    with pytest.raises(PretrainedError, match=f"{weights}: {first} holds NaN or inf weights"):
        pretrained.load(NAME, folder)


def test_weights_that_do_not_fit_the_card_fail_naming_the_policy(tmp_path):
    folder = copy_policy(tmp_path)
    card_path = folder / f"{NAME}.json"
    card = json.loads(card_path.read_text())
    card["actor"]["hidden"] = [64]
    card_path.write_text(json.dumps(card))
    with pytest.raises(PretrainedError, match="do not fit"):
        pretrained.load(NAME, folder)


def test_unknown_name_lists_the_shipped_ones():
    with pytest.raises(PretrainedError, match=NAME) as caught:
        pretrained.load("no_such_policy")
    assert "no_such_policy" in str(caught.value)


def test_policy_follows_the_evaluation_convention():
    policy = pretrained.load(NAME)
    dim = policy.card["actor"]["obs_dim"]
    obs = torch.rand(3, 9, dim) * 2 - 1
    actions = policy(obs, None)
    assert actions.shape == (3, 9, 2) and actions.dtype == torch.float32
    assert actions.abs().max() <= 1
    assert np.allclose(policy(obs.numpy())[1], actions[1].numpy())
    assert torch.allclose(policy(obs[:, :4]), actions[:, :4], atol=1e-6)  # robot by robot


def test_a_loaded_policy_steps_the_env_it_was_trained_in():
    policy = pretrained.load(NAME)
    env = policy.parallel_env(n_agents=9, max_cycles=20)
    observations, _ = env.reset(seed=3)
    while env.agents:
        stacked = np.stack([observations[a] for a in env.agents])
        actions = dict(zip(env.agents, policy(stacked), strict=True))
        observations, rewards, _, _, _ = env.step(actions)
    assert np.isfinite(list(rewards.values())).all()


# --- against the TorchRL actor (the train extra) ------------------------------------------


def test_actions_equal_the_torchrl_actors_from_the_same_weights():
    pytest.importorskip("torchrl")
    from flockzoo.training.policy import as_policy, load_actor

    config, actor = load_actor(f"pretrained:{NAME}")
    assert config.agents == 9 and config.critic == "decentralized"
    dim = pretrained.card(NAME)["actor"]["obs_dim"]
    obs = torch.rand(4, 9, dim) * 2 - 1
    expected = as_policy(actor)(obs, torch.zeros(4, 3, 3, 3))
    assert torch.equal(pretrained.load(NAME)(obs, None), expected)


def test_the_loaded_network_is_the_trained_actors_own_module():
    """One network definition: the pretrained loader builds the class the TorchRL actor wraps,
    from a module that imports no TensorDict (so it runs on the base install)."""
    pytest.importorskip("torchrl")
    from flockzoo.models import SharedActorNet

    net = pretrained.load_net(NAME)
    assert type(net) is SharedActorNet
    assert SharedActorNet.__module__ == "flockzoo.nets.actor"


def test_init_actor_accepts_a_pretrained_policy(tmp_path):
    pytest.importorskip("torchrl")
    from flockzoo.training import TrainConfig, train
    from flockzoo.training.policy import load_actor

    config = TrainConfig(agents=16, epochs=1, steps_per_epoch=20, update_every=20,
                         warmup_steps=10**6, max_cycles=20, progress=False, eval_every=0,
                         init_actor=f"pretrained:{NAME}", critic="decentralized",
                         out=str(tmp_path / "seeded"))  # fmt: skip
    _, seeded = load_actor(train(config).run)  # no update: the actor stays as initialised
    for key, value in pretrained.state_dict(NAME).items():
        assert torch.equal(seeded.module.state_dict()[key], value), key


def test_checkpoint_path_explains_a_pretrained_source():
    pytest.importorskip("torchrl")
    from flockzoo.training import CheckpointError
    from flockzoo.training.resolve import checkpoint_path

    with pytest.raises(CheckpointError, match="shipped policy"):
        checkpoint_path(f"pretrained:{NAME}")


# --- the commands ---------------------------------------------------------------------------


def test_evaluate_takes_a_pretrained_checkpoint(capsys, tmp_path):
    out = tmp_path / "episodes.csv"
    argv = ["evaluate", "--checkpoint", f"pretrained:{NAME}", "--episodes", "1",
            "--max-cycles", "50", "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert f"pretrained:{NAME} on open, n=9" in text  # the card's population and scenario
    assert out.is_file()


def test_evaluate_with_an_unknown_pretrained_name_is_a_one_line_error(capsys):
    assert cli.main(["evaluate", "--checkpoint", "pretrained:nope", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and NAME in err and "Traceback" not in err


def test_render_takes_a_pretrained_checkpoint(tmp_path, capsys):
    out = tmp_path / "flock.gif"
    argv = ["render", "--checkpoint", f"pretrained:{NAME}", "--max-cycles", "10",
            "--frame-every", "5", "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    assert out.is_file() and out.with_suffix(".csv").is_file()


def test_sweep_compares_a_pretrained_label(tmp_path, capsys):
    argv = ["sweep", "--policies", "boids", "--checkpoint", f"learned=pretrained:{NAME}",
            "--scenarios", "open", "--agents", "9", "--seeds", "1", "--episodes", "1",
            "--max-cycles", "20", "--out", str(tmp_path / "sweep")]  # fmt: skip
    assert cli.main(argv) == 0
    rows = (tmp_path / "sweep" / "table.csv").read_text()
    assert "learned" in rows and "boids" in rows


def test_pretrained_evaluation_needs_no_torchrl(tmp_path):
    script = f"""
import sys
sys.modules["torchrl"] = None  # importing either now fails, as in the base install
sys.modules["tensordict"] = None
from flockzoo.evaluation import run_evaluation
from flockzoo.specs import EvalSpec
report = run_evaluation(EvalSpec(checkpoint="pretrained:{NAME}", episodes=1, max_cycles=20))
assert report.env["n_agents"] == 9, report.env
print("ok")
"""
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
        env={"PYTHONPATH": str(REPO), "PATH": ""}, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr


# --- adding a policy: the export script -----------------------------------------------------


@pytest.mark.slow
def test_export_script_turns_a_run_into_a_loadable_policy(tmp_path):
    pytest.importorskip("torchrl")
    from flockzoo.training import TrainConfig, train
    from flockzoo.training.policy import as_policy, load_actor

    run = train(TrainConfig(agents=9, epochs=1, steps_per_epoch=40, update_every=20,
                            warmup_steps=20, max_cycles=30, progress=False, eval_episodes=1,
                            actor_hidden=(32, 16), env_options={"lidar_beams": 12},
                            out=str(tmp_path / "run"))).run  # fmt: skip
    spec = importlib.util.spec_from_file_location(
        "export_pretrained", REPO / "benchmarks" / "export_pretrained.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    zoo = tmp_path / "zoo"
    argv = [str(run), "tiny", "--out", str(zoo), "--measure", "9:2", "4:1", "--max-cycles", "20"]
    assert module.main(argv) == 0
    info = pretrained.card("tiny", zoo)
    assert info["actor"]["hidden"] == [32, 16] and info["actor"]["obs_dim"] == 16
    assert info["env"]["env_options"] == {"version": 1, "lidar_beams": 12}
    assert info["training"]["best"] is not None  # a best.pt run: its best.json is recorded
    assert "--actor-hidden 32 16" in info["training"]["command"]
    assert [row["agents"] for row in info["metrics"]] == [9, 4]
    _, actor = load_actor(run)
    obs = torch.rand(2, 9, 16)
    assert torch.equal(pretrained.load("tiny", zoo)(obs), as_policy(actor)(obs, None))
    with pytest.raises(SystemExit):  # an existing policy is not overwritten without --force
        module.main(argv)
    with pytest.raises(SystemExit):  # the crowd gate is a residual actor's
        module.main([*argv, "--force", "--crowd-radius", "0.7"])


def test_export_can_ship_a_residual_actor_with_its_crowd_gate_set(tmp_path):
    pytest.importorskip("torchrl")
    from flockzoo.nets.residual import ResidualBoidsNet
    from flockzoo.training import train
    from flockzoo.training.policy import load_actor
    from tests.training.tiny import tiny

    run = train(tiny(tmp_path, "res", actor="residual", epochs=1, eval_episodes=1)).run
    zoo = tmp_path / "zoo"
    argv = [str(run), "gated", "--out", str(zoo), "--measure", "9:1", "--max-cycles", "20"]
    assert _export_module().main([*argv, "--crowd-radius", "0.7"]) == 0
    info = pretrained.card("gated", zoo)
    assert info["actor"]["crowd_radius"] == 0.7
    assert info["training"]["crowd_radius_set_at_export"] == 0.7
    assert "gate(obs)" in info["actor"]["output"]
    net = pretrained.load_net("gated", zoo)
    _, actor = load_actor(run)
    assert isinstance(net, ResidualBoidsNet) and net.crowd_radius == 0.7
    assert actor.module.crowd_radius == 0.0  # the run itself is left as it was trained
    for key, value in actor.module.state_dict().items():
        assert torch.equal(net.state_dict()[key], value), key
    with pytest.raises(SystemExit):  # a gate inside the sensor's floor is refused
        _export_module().main([*argv, "--force", "--crowd-radius", "0.05"])


# --- the paper's centralized CNN actor ------------------------------------------------------

PAPER = "tiny_paper"


def _export_module():
    spec = importlib.util.spec_from_file_location(
        "export_pretrained", REPO / "benchmarks" / "export_pretrained.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def paper_zoo(tmp_path_factory):
    """(run folder, zoo folder) of a tiny `--actor paper` run exported as `tiny_paper`."""
    pytest.importorskip("torchrl")
    from flockzoo.training import train
    from tests.training.tiny import tiny

    base = tmp_path_factory.mktemp("paper")
    config = tiny(base, "run", actor="paper", epochs=1, eval_episodes=1,
                  env_options={"action_frame": "world"})  # fmt: skip
    run = train(config).run
    zoo = base / "zoo"
    argv = [str(run), PAPER, "--out", str(zoo), "--measure", "9:1", "--max-cycles", "20"]
    assert _export_module().main(argv) == 0
    return run, zoo


def _worlds(batch: int, n: int = 9, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(observations (B, n, D), state grids (B, k, k, C)) of real worlds a few steps in."""
    from flockzoo.batched import BatchedFlock

    flock = BatchedFlock(num_envs=batch, n_agents=n, seed=seed, action_frame="world")
    obs = flock.reset()
    for _ in range(3):
        obs = flock.step(torch.rand(batch, n, 2) * 2 - 1).obs
    return obs, flock.state()


def _states(batch: int, n: int = 9) -> torch.Tensor:
    return _worlds(batch, n)[1]


def test_a_paper_card_records_the_centralized_actor(paper_zoo):
    _, zoo = paper_zoo
    info = pretrained.card(PAPER, zoo)
    actor = info["actor"]
    assert actor["type"] == "paper" and actor["n_agents"] == 9 and actor["grid_side"] == 3
    assert actor["in_channels"] == 3 and actor["action_frame"] == "world"
    assert info["env"]["env_options"] == {"version": 1, "action_frame": "world"}
    assert "--actor paper" in info["training"]["command"]
    assert [row["agents"] for row in info["metrics"]] == [9]
    policy = pretrained.load(PAPER, zoo)
    assert policy.n_agents == 9 and policy.env_kwargs["action_frame"] == "world"
    assert "paper n=9" in repr(policy)


def test_a_paper_policy_gives_the_trained_torchrl_actors_actions(paper_zoo):
    from flockzoo.nets.paper import PaperActor
    from flockzoo.training.policy import as_policy, load_actor

    run, zoo = paper_zoo
    _, actor = load_actor(run)
    policy = pretrained.load(PAPER, zoo)
    assert type(policy.net) is PaperActor and PaperActor.__module__ == "flockzoo.nets.paper"
    obs, state = _worlds(4)
    expected = as_policy(actor)(obs, state)
    actions = policy(obs, state)
    assert actions.shape == (4, 9, 2) and torch.equal(actions, expected)
    assert torch.equal(policy(None, state), expected)  # the observations are not read
    assert np.array_equal(policy(obs.numpy(), state.numpy()), expected.numpy())
    assert torch.allclose(policy(obs[1], state[1]), expected[1], atol=1e-6)  # unbatched


def test_a_paper_policy_refuses_another_population(paper_zoo):
    _, zoo = paper_zoo
    policy = pretrained.load(PAPER, zoo)
    with pytest.raises(ValueError, match=rf"{PAPER}.*n=9.*n=16"):
        policy(torch.zeros(2, 16, 40), _states(2, n=16))
    with pytest.raises(ValueError, match=rf"{PAPER}.*n=9.*\(2, 4, 4, 3\)"):
        policy(None, _states(2, n=16))
    with pytest.raises(ValueError, match=rf"{PAPER}.*state grid"):
        policy(torch.zeros(2, 9, 40), None)


def test_paper_weights_are_float32_arrays_read_without_pickle(paper_zoo, monkeypatch):
    _, zoo = paper_zoo
    info = pretrained.card(PAPER, zoo)
    with np.load(zoo / info["weights"]["file"], allow_pickle=False) as archive:
        assert archive.files and all(archive[k].dtype == np.dtype("<f4") for k in archive.files)
        assert "head.2.weight" in archive.files and "trunk.layers.0.weight" in archive.files

    def refuse(*args, **kwargs):
        raise AssertionError("pretrained loading unpickled something")

    for attribute in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, attribute, refuse)
    assert pretrained.load(PAPER, zoo)(None, _states(1)).shape == (1, 9, 2)


def test_a_paper_card_whose_sizes_do_not_make_a_network_names_the_policy(paper_zoo, tmp_path):
    _, zoo = paper_zoo
    folder = tmp_path / "zoo"
    shutil.copytree(zoo, folder)
    card_path = folder / f"{PAPER}.json"
    card = json.loads(card_path.read_text())
    card["actor"]["n_agents"] = 16  # no longer grid_side ** 2
    card_path.write_text(json.dumps(card))
    with pytest.raises(PretrainedError, match=rf"{PAPER}.*grid_side"):
        pretrained.load(PAPER, folder)


def test_a_paper_policy_loads_without_torchrl(paper_zoo, tmp_path):
    _, zoo = paper_zoo
    script = f"""
import sys
sys.modules["torchrl"] = None  # importing either now fails, as in the base install
sys.modules["tensordict"] = None
import torch
from flockzoo import pretrained
policy = pretrained.load("{PAPER}", {str(zoo)!r})
assert policy(None, torch.zeros(2, 3, 3, 3)).shape == (2, 9, 2)
print("ok")
"""
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
        env={"PYTHONPATH": str(REPO), "PATH": ""}, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr


def test_pretrained_actor_gives_a_torchrl_paper_actor(paper_zoo):
    from flockzoo.models import STATE_KEY, PaperActor
    from flockzoo.training.policy import as_policy, load_actor, pretrained_actor

    run, zoo = paper_zoo
    config, actor = pretrained_actor(PAPER, directory=zoo)
    assert config.actor == "paper"
    assert config.env_options == {"version": 1, "action_frame": "world"}
    assert isinstance(actor.module, PaperActor) and actor.in_keys == [STATE_KEY]
    _, trained = load_actor(run)
    obs, state = _worlds(2)
    assert torch.equal(as_policy(actor)(obs, state), as_policy(trained)(obs, state))


def test_evaluate_and_init_actor_take_a_pretrained_paper_policy(paper_zoo, tmp_path, monkeypatch):
    """`pretrained:NAME` of a paper policy: `evaluate` runs it at its n with the card's env
    options (the world action frame), and `--init-actor` seeds a paper run with its weights."""
    from flockzoo.evaluation import run_evaluation
    from flockzoo.specs import EvalSpec
    from flockzoo.training import train
    from flockzoo.training.policy import load_actor
    from tests.training.tiny import tiny

    _, zoo = paper_zoo
    folder = pretrained._folder
    monkeypatch.setattr(pretrained, "_folder", lambda d: folder(zoo if d is None else d))
    report = run_evaluation(EvalSpec(checkpoint=f"pretrained:{PAPER}", episodes=1, max_cycles=20))
    assert report.env["n_agents"] == 9 and report.env["action_frame"] == "world"
    with pytest.raises(ValueError, match=rf"{PAPER}.*n=9"):
        run_evaluation(EvalSpec(checkpoint=f"pretrained:{PAPER}", agents=16, episodes=1,
                                max_cycles=5))  # fmt: skip
    config = tiny(tmp_path, "seeded", actor="paper", epochs=1, warmup_steps=10**6,
                  eval_every=0, init_actor=f"pretrained:{PAPER}")  # fmt: skip
    _, seeded = load_actor(train(config).run)  # no update: the actor stays as initialised
    for key, value in pretrained.state_dict(PAPER, zoo).items():
        assert torch.equal(seeded.module.state_dict()[key], value), key


def test_a_paper_policy_steps_the_pettingzoo_env_from_its_state(paper_zoo):
    """What the wheel smoke does with every shipped policy: the PettingZoo env's `state()`
    is the grid the paper actor reads, at the policy's own population."""
    _, zoo = paper_zoo
    policy = pretrained.load(PAPER, zoo)
    env = policy.parallel_env(n_agents=policy.n_agents, max_cycles=10)
    observations, _ = env.reset(seed=3)
    while env.agents:
        stacked = np.stack([observations[a] for a in env.agents])
        actions = policy(stacked, env.state())
        assert actions.shape == (9, 2) and actions.dtype == np.float32
        observations, rewards, _, _, _ = env.step(dict(zip(env.agents, actions, strict=True)))
    assert np.isfinite(list(rewards.values())).all()


def test_export_refuses_to_measure_a_paper_actor_at_another_population(paper_zoo, tmp_path):
    run, _ = paper_zoo
    with pytest.raises(SystemExit):
        _export_module().main([str(run), "other", "--out", str(tmp_path), "--measure", "16:1"])
    assert not list(tmp_path.iterdir())


def test_the_general_policy_runs_in_the_env_its_card_describes():
    """`flock` reads the lookahead and trained on fresh maps: its env_kwargs build an env it
    can act in (the option that changes its observation kept, the map draw made safe for a
    scenario without seeds), and a plain env's observation is refused naming the option."""
    import numpy as np

    policy = pretrained.load("flock")
    env = policy.parallel_env()
    obs, _ = env.reset(seed=0)
    stacked = np.stack([obs[a] for a in env.agents])
    assert stacked.shape[-1] == 42 and policy(stacked).shape == (len(env.agents), 2)
    with pytest.raises(ValueError, match="path_lookahead"):
        policy(stacked[:, :40])


def _edit_card(folder: Path, edit) -> Path:
    path = folder / f"{NAME}.json"
    card = json.loads(path.read_text())
    edit(card)
    path.write_text(json.dumps(card))
    return path


@pytest.mark.parametrize("where", ["parent", "absolute", "link_out"])
def test_a_card_whose_weights_leave_its_folder_is_refused(tmp_path, where):
    import os

    folder = copy_policy(tmp_path)
    outside = tmp_path / "outside.npz"
    shutil.copy(folder / f"{NAME}.npz", outside)
    os.mkfifo(tmp_path / "fifo.npz")  # what a path out of the folder could reach: it would hang
    name = {"parent": "../fifo.npz", "absolute": str(tmp_path / "fifo.npz"), "link_out": "l.npz"}
    (folder / "l.npz").symlink_to(outside)

    def edit(card):
        card["weights"]["file"] = name[where]

    _edit_card(folder, edit)
    with pytest.raises(PretrainedError, match=r"not inside|leads out of") as caught:
        pretrained.load(NAME, folder)
    assert f"{NAME}.json" in str(caught.value)


def test_weights_that_are_a_fifo_a_device_or_a_zip_bomb_are_refused(tmp_path):
    import os
    import zipfile

    folder = copy_policy(tmp_path)
    weights = folder / f"{NAME}.npz"
    weights.unlink()
    os.mkfifo(weights)
    with pytest.raises(PretrainedError, match=f"{weights}: not a regular file"):
        pretrained.load(NAME, folder)
    weights.unlink()
    weights.symlink_to("/dev/zero")
    with pytest.raises(PretrainedError, match=f"'{weights.name}' leads out of {folder}"):
        pretrained.load(NAME, folder)
    weights.unlink()
    with zipfile.ZipFile(weights, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("mlp.0.weight.npy", b"\0" * (pretrained.MAX_WEIGHTS_BYTES + 1))
    assert weights.stat().st_size < 2**20

    def edit(card):
        card["weights"]["sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()

    _edit_card(folder, edit)
    with pytest.raises(PretrainedError, match="MAX_WEIGHTS_BYTES"):
        pretrained.load(NAME, folder)


@pytest.mark.parametrize(
    ("field", "value"),
    [("hidden", [10**6, 10**6]), ("hidden", [True]), ("obs_dim", "40"), ("hidden", "wide")],
)
def test_card_sizes_that_do_not_describe_its_weights_are_refused_before_building(
    tmp_path, field, value
):
    folder = copy_policy(tmp_path)

    def edit(card):
        card["actor"][field] = value

    _edit_card(folder, edit)
    with pytest.raises(PretrainedError, match=f"pretrained policy '{NAME}'"):
        pretrained.load(NAME, folder)


def test_a_card_that_is_deep_huge_or_mistyped_is_one_clear_error(tmp_path):
    folder = copy_policy(tmp_path)
    path = folder / f"{NAME}.json"
    for text in ("[" * 100_000, '{"n": ' + "1" * 5000 + "}", "\xff", '{"format": 5}'):
        path.write_text(text, encoding="latin-1")
        with pytest.raises(PretrainedError, match=str(path)):
            pretrained.load(NAME, folder)
    with open(path, "wb") as handle:
        handle.truncate(pretrained.MAX_CARD_BYTES + 1)
    with pytest.raises(PretrainedError, match="MAX_CARD_BYTES"):
        pretrained.load(NAME, folder)
