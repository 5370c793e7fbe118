"""DDPG pipeline: config, one update, resume equality, checkpoints, CLI smoke runs."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from flockzoo import cli
from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.training import CheckpointError, TrainConfig, builders, train
from flockzoo.training.checkpoint import epoch_file, load_checkpoint, read_record, write_record
from flockzoo.training.policy import as_policy, load_actor
from flockzoo.training.update import Learner
from tests.training.anchor import ddpg_loss
from tests.training.interrupt import comparable, train_until_killed
from tests.training.tiny import TINY, folder_digest, tiny


def test_config_defaults_are_the_papers():
    """The paper's values, but for the actor's learning rate (3e-4 drifted in longer runs) and
    the algorithm (TD3: DDPG did not hold what it learned)."""
    c = TrainConfig()
    assert (c.lr_actor, c.algorithm) == (1e-4, "td3")
    assert (c.lr_critic, c.batch_size, c.epochs, c.steps_per_epoch) == (
        3e-4,
        32,
        50,
        1000,
    )
    assert c.agents == 100 and c.derived.updates_per_batch * c.derived.batches_per_epoch == 1000


def test_updates_per_step_sets_updates_per_batch():
    assert TrainConfig(update_every=50, updates_per_step=0.5).derived.updates_per_batch == 25
    assert TrainConfig(update_every=50, updates_per_step=2.0).derived.updates_per_batch == 100


@pytest.mark.parametrize(
    "bad",
    [
        {"actor": "big"},
        {"epochs": 0},
        {"tau": 0.0},
        {"steps_per_epoch": 30, "update_every": 20},
        {"updates_per_step": 0.0},
        {"updates_per_step": 0.31, "update_every": 50},
    ],
)
def test_bad_config_raises(bad):
    with pytest.raises(ValueError, match="TrainConfig"):
        TrainConfig(**bad)


@pytest.mark.parametrize(
    ("flag", "value", "field"),
    [
        ("--lr-actor", "-1", "lr_actor"),
        ("--lr-actor", "nan", "lr_actor"),
        ("--lr-critic", "0", "lr_critic"),
        ("--lr-critic", "inf", "lr_critic"),
        ("--noise-sigma", "-1", "noise_sigma"),
        ("--noise-sigma", "nan", "noise_sigma"),
        ("--noise-sigma-end", "0.5", "noise_sigma_end"),
        ("--reward-scale", "nan", "reward_scale"),
        ("--reward-offset", "inf", "reward_offset"),
        ("--device", "cuda:evil", "device"),
        ("--device", "gpu", "device"),
    ],
)
def test_a_bad_train_flag_is_one_line_naming_it_before_anything_runs(
    tmp_path, capsys, flag, value, field
):
    out = tmp_path / "run"
    code = cli.main(["train", "--agents", "9", "--epochs", "1", "--out", str(out), flag, value])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"TrainConfig.{field}" in err, err
    assert not out.exists()


@pytest.mark.parametrize("device", ["cuda", "cuda:0", "cuda:3"])
def test_a_cuda_device_torch_cannot_use_is_one_line_before_anything_is_written(
    tmp_path, capsys, monkeypatch, device
):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: device == "cuda:3")
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    out = tmp_path / "run"
    code = cli.main(["train", "--agents", "9", "--out", str(out), "--device", device])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"TrainConfig.device {device!r}" in err, err
    assert ("--device cpu" in err) if device != "cuda:3" else ("cuda:0 to cuda:0" in err)
    assert not out.exists()


@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("env_options", [], "env_options must be a mapping"),
        ("env_options", 5, "env_options must be a mapping"),
        ("device", 5, "device must be a string"),
        ("seed", "x", "seed must be a whole number"),
        ("actor_hidden", 5, "actor_hidden must be a list of whole numbers"),
        ("progress", "yes", "progress must be true or false"),
        ("lr_actor", True, "lr_actor must be a number"),
    ],
)
def test_a_saved_config_of_the_wrong_type_names_the_file_and_field(
    tmp_path, finished_run, capsys, field, value, says
):
    import json
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(finished_run, run)
    saved = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**saved, field: value}))
    with pytest.raises(CheckpointError, match=f"{run / 'config.json'}.*TrainConfig.{says}"):
        train(TrainConfig(), resume=run)
    code = cli.main(["evaluate", "--checkpoint", str(run), "--episodes", "1"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"TrainConfig.{says}" in err, err


def test_run_folder_outputs(finished_run):
    for name in ("config.json", "metrics.csv", "reward.png", "q_value.png"):
        assert (finished_run / name).is_file(), name
    assert epoch_file(finished_run / "checkpoints", 1).is_file()
    rows = (finished_run / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,agents,reward,q_value") and len(rows) == 3


def _resumed_against_uninterrupted(
    tmp_path: Path, monkeypatch, name: str, networks: tuple[str, ...], **overrides
) -> dict:
    """Train a tiny run killed after epoch 0, resume it, train the same config uninterrupted,
    and check both give the same rows and, at epoch 1, the same `networks`; the resumed
    run's epoch-1 state."""
    config = tiny(tmp_path, name, **overrides)
    train_until_killed(config, 0, monkeypatch)
    resumed = train(TrainConfig(), resume=config.out)
    reference = train(dataclasses.replace(config, out=str(tmp_path / f"{name}_reference")))
    assert comparable(resumed.rows) == comparable(reference.rows)
    a = load_checkpoint(epoch_file(Path(config.out) / "checkpoints", 1))["state"]
    b = load_checkpoint(epoch_file(reference.run / "checkpoints", 1))["state"]
    for net in networks:
        assert a[net].keys() == b[net].keys()
        assert all(torch.equal(a[net][k], b[net][k]) for k in a[net])
    return a


def test_resume_after_interruption_equals_uninterrupted(tmp_path, finished_run, monkeypatch):
    networks = ("actor", "critic", "actor_target", "critic_target")
    _resumed_against_uninterrupted(tmp_path, monkeypatch, "interrupted", networks)


def test_a_td3_run_resumes_exactly_with_both_critics(tmp_path, monkeypatch):
    networks = ("actor", "critic", "critic2", "actor_target", "critic_target", "critic2_target")
    a = _resumed_against_uninterrupted(tmp_path, monkeypatch, "td3", networks, algorithm="td3")
    assert not all(torch.equal(a["critic"][k], a["critic2"][k]) for k in a["critic"])


@pytest.mark.filterwarnings("ignore:No target network updater")
def test_a_checkpoint_in_the_ddpg_loss_layout_resumes_exactly(tmp_path, monkeypatch):
    """Checkpoints of the trainer that kept its critic and targets in TorchRL's `DDPGLoss`
    hold them in one `loss` entry, that loss's state dict; they migrate on load, and the run
    resumes to the uninterrupted one."""
    config = tiny(tmp_path, "old_layout")
    train_until_killed(config, 0, monkeypatch)
    path = epoch_file(Path(config.out) / "checkpoints", 0)
    payload = read_record(path, "checkpoint")
    state = payload["state"]
    env = builders.make_env(config)
    nets = {
        "actor": builders.make_actor(config, env.core.obs_dim),
        "critic": builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim),
    }
    nets["actor_target"], nets["critic_target"] = (
        copy.deepcopy(nets["actor"]),
        copy.deepcopy(nets["critic"]),
    )
    for name, net in nets.items():
        net.load_state_dict(state.pop(name))
    loss = ddpg_loss(*nets.values(), config.critic, config.gamma)
    state["actor"] = nets["actor"].state_dict()
    state["loss"] = loss.state_dict()
    assert any(k.startswith("target_value_network_params.module.") for k in state["loss"])
    write_record(path, "checkpoint", payload)

    migrated = load_checkpoint(path)["state"]
    assert "loss" not in migrated
    for name, net in nets.items():
        assert migrated[name].keys() == net.state_dict().keys()
        assert all(torch.equal(migrated[name][k], v) for k, v in net.state_dict().items())
    resumed = train(TrainConfig(), resume=config.out)
    reference = train(dataclasses.replace(config, out=str(tmp_path / "reference")))
    assert comparable(resumed.rows) == comparable(reference.rows)


def test_a_checkpoint_loss_entry_of_unknown_keys_is_refused(tmp_path, finished_run):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(finished_run, run)
    path = epoch_file(run / "checkpoints", 1)
    payload = read_record(path, "checkpoint")
    payload["state"]["loss"] = {"some_other_params.weight": torch.zeros(2)}
    write_record(path, "checkpoint", payload)
    with pytest.raises(CheckpointError, match=f"{path}.*some_other_params"):
        load_checkpoint(path)


def test_resuming_a_finished_run_says_so_and_changes_nothing(finished_run):
    before = folder_digest(finished_run)
    with pytest.warns(UserWarning, match="already finished its 2 epochs"):
        result = train(TrainConfig(), resume=finished_run)
    assert len(result.rows) == 2
    assert folder_digest(finished_run) == before


def test_corrupt_checkpoint_raises_and_leaves_the_run_untouched(tmp_path, finished_run):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(finished_run, run)
    epoch_file(run / "checkpoints", 1).write_bytes(b"not a checkpoint")
    before = folder_digest(run)
    with pytest.raises(CheckpointError, match="corrupt"):
        train(TrainConfig(), resume=run)
    assert folder_digest(run) == before


def test_mismatched_checkpoint_raises(tmp_path, finished_run):
    import shutil

    run = tmp_path / "other"
    shutil.copytree(finished_run, run)
    other = dataclasses.replace(TrainConfig.load(run / "config.json"), seed=99)
    (run / "config.json").write_text(other.to_json())
    with pytest.raises(CheckpointError, match=r"different run configuration.*seed"):
        train(TrainConfig(), resume=run)


def test_new_run_never_overwrites_an_existing_one(finished_run):
    before = folder_digest(finished_run)
    config = TrainConfig.load(finished_run / "config.json")
    with pytest.raises(CheckpointError, match="already holds a run"):
        train(config)
    assert folder_digest(finished_run) == before


@pytest.mark.parametrize("critic", ["team", "grid", "decentralized", "centralized"])
def test_one_ddpg_update_on_a_fixed_batch_lowers_the_critic_loss(critic):
    # the trainer's own update (Learner.update: critic step, actor step, the Polyak step)
    torch.manual_seed(0)
    options = {"per_agent_reward": True} if critic != "team" else {}
    config = TrainConfig(
        **{**TINY, "algorithm": "ddpg", "lr_critic": 1e-3, "critic": critic, "env_options": options}
    )
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    critic_module = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    learner = Learner.build(config, actor, critic_module)
    with torch.no_grad():
        batch = env.rollout(32, actor, break_when_any_done=False)
    batch = builders.team_transitions(
        batch,
        config.reward_scale,
        config.reward_offset,
        config.critic,
        goal_value=config.derived.goal_value,
    )
    before = learner.critic_loss(batch)[0].item()
    stats = [learner.update(batch) for _ in range(5)]
    assert stats[0].critic_loss == pytest.approx(before)  # reported before its own step
    assert learner.updates == 5
    assert learner.critic_loss(batch)[0].item() < before


def test_checkpoint_round_trip_gives_the_same_actions(finished_run):
    """The folder loads its best epoch's checkpoint (best.json names it), weights unchanged."""
    _, actor = load_actor(finished_run)
    best = json.loads((finished_run / "best.json").read_text())["epoch"]
    saved = load_checkpoint(epoch_file(finished_run / "checkpoints", best))["state"]["actor"]
    assert all(torch.equal(actor.state_dict()[k], v) for k, v in saved.items())
    obs = torch.rand(2, 9, 40)
    state = torch.rand(2, 3, 3, 3)
    first = as_policy(actor)(obs, state)
    _, again = load_actor(finished_run)
    torch.testing.assert_close(as_policy(again)(obs, state), first)
    assert first.shape == (2, 9, 2) and first.abs().max() <= 1


def test_paper_actor_trains(tmp_path):
    result = train(tiny(tmp_path, "paper", actor="paper", epochs=1))
    assert len(result.rows) == 1 and result.rows[0]["updates"] > 0


def test_paper_actor_reads_the_occupancy_channel(tmp_path):
    # the state grid has a fourth channel with state_occupancy: the CNN actor must take it
    config = tiny(tmp_path, "occ", actor="paper", epochs=1, eval_every=0,
                  env_options={"state_occupancy": True})  # fmt: skip
    result = train(config)
    assert result.rows[0]["updates"] > 0
    _, actor = load_actor(result.run)
    core = BatchedFlock(num_envs=2, n_agents=9, config=FlockConfig(state_occupancy=True))
    action = as_policy(actor)(core.reset(seed=0), core.state())
    assert core.state().shape[-1] == 4 and action.shape == (2, 9, 2)


def test_cli_train_evaluate_render(tmp_path, capsys):
    out = tmp_path / "cli"
    assert (
        cli.main(
            [
                "train",
                "--agents",
                "9",
                "--epochs",
                "1",
                "--steps-per-epoch",
                "20",
                "--update-every",
                "10",
                "--warmup-steps",
                "10",
                "--max-cycles",
                "20",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert "reward" in capsys.readouterr().out
    assert (
        cli.main(["evaluate", "--checkpoint", str(out), "--episodes", "2", "--max-cycles", "20"])
        == 0
    )
    assert "success_rate" in capsys.readouterr().out
    gif = tmp_path / "episode.gif"
    assert (
        cli.main(["render", "--checkpoint", str(out), "--max-cycles", "12", "--out", str(gif)]) == 0
    )
    assert gif.is_file() and gif.with_suffix(".csv").is_file()
    assert cli.main(["evaluate", "--policy", "path", "--episodes", "2", "--max-cycles", "15"]) == 0


def test_cli_resume_of_a_missing_run_is_a_clear_error(tmp_path, capsys):
    assert cli.main(["train", "--resume", str(tmp_path / "nothing")]) == 2
    assert "not a flockzoo run folder" in capsys.readouterr().err
    assert not (tmp_path / "nothing").exists()


@pytest.mark.slow
def test_two_collector_worker_processes(tmp_path):
    result = train(tiny(tmp_path, "workers", workers=2, epochs=1))
    row = result.rows[0]
    assert row["frames"] == 2 * TINY["steps_per_epoch"]  # both workers' worlds were collected
    assert row["updates"] > 0


def test_tensorboard_logs_when_asked(tmp_path):
    pytest.importorskip("tensorboard")
    run = train(tiny(tmp_path, "tb", epochs=1, tensorboard=True)).run
    assert any((run / "tensorboard").iterdir())


def test_tensorboard_gets_every_epoch_and_is_closed_also_on_ctrl_c(tmp_path, monkeypatch):
    """The log step's TensorBoard writer, without the tensorboard package: a stand-in
    SummaryWriter records what the run writes."""
    import sys
    import types

    writers = []

    class Writer:
        def __init__(self, folder):
            self.folder, self.scalars, self.closed = folder, [], False
            writers.append(self)

        def add_scalar(self, tag, value, step):
            self.scalars.append((tag, step))

        def flush(self):
            pass

        def close(self):
            self.closed = True

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard",
                        types.SimpleNamespace(SummaryWriter=Writer))  # fmt: skip
    train(tiny(tmp_path, "tb", tensorboard=True, eval_every=0))
    (writer,) = writers
    assert writer.closed and writer.folder == str(tmp_path / "tb" / "tensorboard")
    assert {step for tag, step in writer.scalars if tag == "train/reward"} == {0, 1}

    train_until_killed(tiny(tmp_path, "tb_stopped", tensorboard=True, eval_every=0), 0, monkeypatch)
    assert writers[-1].closed and {s for _, s in writers[-1].scalars} == set()


def test_exported_policy_matches_the_trained_actor(tmp_path, finished_run):
    from flockzoo.export import export_actor, load_exported

    _, actor = load_actor(finished_run)
    path = export_actor(actor, tmp_path / "actor.pt", obs_dim=40)
    exported = load_exported(path)
    obs = torch.rand(16, 40)
    with torch.no_grad():
        expected = actor.module(obs)
    torch.testing.assert_close(torch.as_tensor(exported(obs)), expected, atol=1e-6, rtol=0)


def test_per_robot_critic_trains_on_per_agent_rewards(tmp_path):
    config = tiny(
        tmp_path, "robot_critic", epochs=1, critic="grid", env_options={"per_agent_reward": True}
    )
    result = train(config)
    assert result.rows[0]["updates"] > 0 and np.isfinite(result.rows[0]["q_value"])
    _, actor = load_actor(result.run)
    assert as_policy(actor)(torch.rand(1, 9, 40), torch.rand(1, 3, 3, 3)).shape == (1, 9, 2)


def test_init_actor_seeds_a_run_at_another_population_size(tmp_path, finished_run):
    # no update happens (warm-up longer than the run), so the actor stays as initialised
    config = tiny(
        tmp_path, "seeded", agents=16, epochs=1, warmup_steps=10**6, init_actor=str(finished_run)
    )
    run = train(config).run
    _, seeded = load_actor(run)
    _, source = load_actor(finished_run)
    for key, value in source.state_dict().items():
        assert torch.equal(seeded.state_dict()[key], value), key


def test_init_actor_that_does_not_fit_raises(tmp_path, finished_run):
    config = tiny(tmp_path, "misfit", epochs=1, actor_hidden=(32,), init_actor=str(finished_run))
    with pytest.raises(CheckpointError, match="does not fit"):
        train(config)


def test_actor_warmup_trains_only_the_critic(tmp_path, finished_run):
    config = tiny(
        tmp_path, "critic_first", epochs=1, init_actor=str(finished_run), actor_warmup_updates=10**6
    )
    result = train(config)
    assert result.rows[0]["updates"] > 0
    _, actor = load_actor(result.run)
    _, source = load_actor(finished_run)
    assert all(torch.equal(actor.state_dict()[k], v) for k, v in source.state_dict().items())
    assert np.isfinite(result.rows[0]["critic_loss"])  # the critic did learn meanwhile


@pytest.mark.parametrize("critic", ["team", "grid"])
def test_reaching_the_goal_is_worth_staying_at_the_cap_forever(critic):
    """The trainer's env has no arrival bonus; a terminated (goal) transition's learning
    reward adds gamma / (1 - gamma) * (R_max - offset) * scale instead, so ending the episode
    at the goal never forfeits the (positive) rewards of later steps."""
    options = {"per_agent_reward": True} if critic != "team" else {}
    env_options = {**options, "reward_goal": 2.0, "version": 0}
    v0 = {"gamma": 0.9, "reward_offset": 100.0, "reward_scale": 0.01}  # flock_v0's learning reward
    config = TrainConfig(**{**TINY, **v0, "critic": critic, "env_options": env_options})
    env = builders.make_env(config)
    assert env.core.config.reward_goal == 0.0  # the trainer's env: per-step rewards only
    assert config.derived.goal_value == pytest.approx(0.9 / 0.1 * 100.0 * 0.01)
    # flock_v1's reward is a per-step cost: arriving ends it, and the terminal value 0 is right
    assert TrainConfig(**{**TINY, "critic": critic}).derived.goal_value == 0.0
    batch = env.rollout(3, break_when_any_done=False)[0]  # (3,) steps of the one world
    batch["next", "robot", "terminated"][1] = True  # the second step reaches the goal
    plain = builders.team_transitions(batch.clone(), 0.01, 100.0, critic)
    valued = builders.team_transitions(batch.clone(), 0.01, 100.0, critic, goal_value=9.0)
    key = ("next", "reward") if critic == "team" else ("next", "robot", "reward")
    added = valued[key] - plain[key]
    torch.testing.assert_close(added[1], torch.full_like(added[1], 9.0))
    torch.testing.assert_close(added[[0, 2]], torch.zeros_like(added[[0, 2]]))


def test_plots_are_redrawn_at_most_every_interval_and_at_the_end(tmp_path, monkeypatch):
    """metrics.csv follows every epoch; the plots wait for PLOT_INTERVAL_S, and the end of
    the session draws what is left, so a finished run's plots show every epoch."""
    from flockzoo.training import logs

    drawn: list[int] = []
    real = logs.plot_curves

    def counted(rows, *args, **kwargs):
        drawn.append(len(rows))
        return real(rows, *args, **kwargs)

    monkeypatch.setattr(logs, "plot_curves", counted)
    monkeypatch.setattr(logs, "PLOT_INTERVAL_S", 1e9)
    run = tmp_path / "slow_plots"
    csv_rows: list[int] = []

    def on_epoch(row: dict) -> None:
        csv_rows.append(len(logs.read_rows(run / "metrics.csv")))

    train(tiny(tmp_path, "slow_plots", epochs=3), on_epoch=on_epoch)
    assert csv_rows == [1, 2, 3] and drawn == [3]
    assert (run / "reward.png").is_file()
    drawn.clear()
    monkeypatch.setattr(logs, "PLOT_INTERVAL_S", 0.0)
    train(tiny(tmp_path, "every_epoch", epochs=3))
    assert drawn == [1, 2, 3]  # nothing left to draw at the end


def test_train_hands_frozen_objects_back_and_respects_a_callers_freeze(tmp_path):
    """train() freezes the long-lived objects for the run (fewer costly full collections)
    and unfreezes them after; a caller that froze objects itself keeps them frozen."""
    import gc

    assert gc.get_freeze_count() == 0
    train(tiny(tmp_path, "freeze", epochs=1))
    assert gc.get_freeze_count() == 0
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        train(tiny(tmp_path, "callers_freeze", epochs=1))
        # still frozen (a few frozen objects may have been freed by reference counting)
        assert gc.get_freeze_count() > 0.99 * frozen
    finally:
        gc.unfreeze()
