"""Deterministic evaluation during training and the best checkpoint (best.pt, best.json)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

from flockzoo import cli
from flockzoo.batched import BatchedFlock
from flockzoo.training import CheckpointError, TrainConfig, train
from flockzoo.training import checkpoint as checkpoint_module
from flockzoo.training import loop as training_loop
from flockzoo.training.checkpoint import epoch_file, load_checkpoint
from flockzoo.training.logs import read_rows
from flockzoo.training.policy import load_actor
from flockzoo.training.resolve import checkpoint_path
from tests.training.interrupt import comparable, train_until_killed

EVAL = ("eval_success", "eval_time_to_goal", "eval_contacts", "eval_reward")
TINY = dict(
    agents=9,
    epochs=3,
    steps_per_epoch=40,
    update_every=20,
    warmup_steps=20,
    max_cycles=30,
    eval_episodes=2,
    progress=False,
)


def tiny(tmp_path: Path, name: str, **overrides) -> TrainConfig:
    return TrainConfig(**{**TINY, **overrides, "out": str(tmp_path / name)})


def expected_best(rows: list[dict]) -> int:
    """The documented order, written out independently of the library: higher success, then
    lower time to goal (none = slowest), fewer contacts, higher reward; first of equals."""
    evaluated = [r for r in rows if not math.isnan(r["eval_success"])]

    def key(r):
        time = r["eval_time_to_goal"] if not math.isnan(r["eval_time_to_goal"]) else math.inf
        return (-r["eval_success"], time, r["eval_contacts"], -r["eval_reward"], r["epoch"])

    return int(min(evaluated, key=key)["epoch"])


def actor_of(file: Path) -> dict:
    return load_checkpoint(file)["state"]["actor"]


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A real run: three epochs, each evaluated on two held-out episodes."""
    return train(tiny(tmp_path_factory.mktemp("eval"), "run")).run


SCRIPTED = [  # success, time to goal, contacts, reward: epoch 1 wins on success alone
    (0.5, 40.0, 1.0, 150.0),
    (1.0, 50.0, 2.0, 120.0),
    (1.0, 50.0, 2.0, 119.0),  # ties epoch 1 up to a lower reward: not better
]


@pytest.fixture(scope="module")
def scripted(tmp_path_factory) -> Path:
    """A run whose evaluations are scripted so that its best epoch (1) is not its last."""
    scores = iter(SCRIPTED)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(
            training_loop,
            "evaluate_actor",
            lambda config, actor: dict(zip(EVAL, next(scores), strict=True)),
        )
        return train(tiny(tmp_path_factory.mktemp("scripted"), "run")).run


def test_a_run_writes_the_evaluation_columns_best_files_and_plot(run):
    rows = read_rows(run / "metrics.csv")
    assert len(rows) == 3
    for row in rows:
        assert 0.0 <= row["eval_success"] <= 1.0
        assert row["eval_contacts"] >= 0.0 and math.isfinite(row["eval_reward"])
        if row["eval_success"] == 0.0:
            assert math.isnan(row["eval_time_to_goal"])
    saved = load_checkpoint(epoch_file(run / "checkpoints", 2))["state"]["rows"]
    assert comparable(saved) == comparable(read_rows(run / "metrics.csv"))
    assert (run / "success.png").stat().st_size > 0
    best = json.loads((run / "best.json").read_text())
    assert best["epoch"] == expected_best(rows)
    assert best["eval_episodes"] == 2 and best["eval_seed"] == TrainConfig().eval_seed
    payload = load_checkpoint(run / "checkpoints" / "best.pt")
    assert payload["epoch"] == best["epoch"]
    assert TrainConfig.from_json(payload["config"]) == TrainConfig.load(run / "config.json")
    assert same_weights(
        payload["state"]["actor"], actor_of(epoch_file(run / "checkpoints", best["epoch"]))
    )
    row = rows[best["epoch"]]
    for key in EVAL:
        assert payload["state"]["eval"][key] == pytest.approx(row[key], nan_ok=True)


def test_the_evaluation_is_flockzoo_evaluate_on_held_out_seeds(run):
    """The last epoch's row equals `flockzoo evaluate` of that checkpoint with the eval seed."""
    from flockzoo.evaluation import evaluate
    from flockzoo.training.policy import as_policy

    config, actor = load_actor(f"{run}:last")
    summary = evaluate(as_policy(actor), n_agents=9, episodes=2, seed=config.eval_seed,
                       max_cycles=30, **config.flock_options()).summary()  # fmt: skip
    row = read_rows(run / "metrics.csv")[-1]
    assert row["eval_success"] == summary["success_rate"]
    assert row["eval_contacts"] == pytest.approx(summary["contact_events_per_robot_minute"])
    assert row["eval_reward"] == pytest.approx(summary["reward"])


def test_best_is_the_argmax_under_the_documented_order(scripted):
    rows = read_rows(scripted / "metrics.csv")
    assert [tuple(r[k] for k in EVAL) for r in rows] == SCRIPTED
    assert expected_best(rows) == 1
    assert json.loads((scripted / "best.json").read_text())["epoch"] == 1
    assert load_checkpoint(scripted / "checkpoints" / "best.pt")["epoch"] == 1


def test_a_run_folder_loads_its_best_epoch_and_run_last_its_latest(scripted):
    checkpoints = scripted / "checkpoints"
    assert checkpoint_path(scripted) == checkpoints / "best.pt"
    assert checkpoint_path(f"{scripted}:best") == checkpoints / "best.pt"
    assert checkpoint_path(f"{scripted}:last") == epoch_file(checkpoints, 2)
    assert checkpoint_path(f"{scripted}:0") == epoch_file(checkpoints, 0)
    assert checkpoint_path(epoch_file(checkpoints, 2)) == epoch_file(checkpoints, 2)
    best, last = actor_of(epoch_file(checkpoints, 1)), actor_of(epoch_file(checkpoints, 2))
    assert not same_weights(best, last)  # the test means something: the actor changed
    assert same_weights(load_actor(scripted)[1].state_dict(), best)
    assert same_weights(load_actor(f"{scripted}:last")[1].state_dict(), last)
    with pytest.raises(CheckpointError, match=r"epoch_0007\.pt does not exist"):
        checkpoint_path(f"{scripted}:7")
    with pytest.raises(CheckpointError, match="nowhere"):
        checkpoint_path(f"{scripted.parent / 'nowhere'}:last")


def test_cli_evaluate_reads_the_best_checkpoint_by_default(scripted, monkeypatch, capsys):
    read = []
    original = checkpoint_module.read_record
    monkeypatch.setattr(
        checkpoint_module,
        "read_record",
        lambda path, *a: read.append(Path(path)) or original(path, *a),
    )
    flags = ["--episodes", "1", "--max-cycles", "5"]
    assert cli.main(["evaluate", "--checkpoint", str(scripted), *flags]) == 0
    assert set(read) == {scripted / "checkpoints" / "best.pt"}
    read.clear()
    assert cli.main(["evaluate", "--checkpoint", f"{scripted}:last", *flags]) == 0
    assert set(read) == {epoch_file(scripted / "checkpoints", 2)}
    assert "success_rate" in capsys.readouterr().out


def test_init_actor_starts_from_the_best_epoch(tmp_path, scripted):
    # warm-up longer than the run: no update, so the actor stays as initialised
    config = tiny(tmp_path, "seeded", epochs=1, warmup_steps=10**6, eval_every=0,
                  init_actor=str(scripted))  # fmt: skip
    seeded = train(config).run
    assert not (seeded / "checkpoints" / "best.pt").exists()  # eval_every 0: no best
    assert same_weights(
        load_actor(seeded)[1].state_dict(), actor_of(epoch_file(scripted / "checkpoints", 1))
    )


def test_resume_with_evaluation_equals_the_uninterrupted_run(tmp_path, run, monkeypatch):
    config = tiny(tmp_path, "interrupted")
    train_until_killed(config, 1, monkeypatch)  # dies before epoch 1's best file is written
    resumed = train(TrainConfig(), resume=config.out)
    assert comparable(resumed.rows) == comparable(read_rows(run / "metrics.csv"))
    ours, reference = Path(config.out), run
    assert json.loads((ours / "best.json").read_text()) == json.loads(
        (reference / "best.json").read_text()
    )
    a, b = (load_checkpoint(r / "checkpoints" / "best.pt") for r in (ours, reference))
    assert a["epoch"] == b["epoch"]
    assert comparable([a["state"]["eval"]]) == comparable([b["state"]["eval"]])
    assert same_weights(a["state"]["actor"], b["state"]["actor"])


def test_evaluation_leaves_training_untouched(tmp_path, run):
    """Evaluating draws on none of the training generators: the same run without evaluations
    trains identically."""
    quiet = train(tiny(tmp_path, "quiet", eval_every=0)).rows
    assert all(math.isnan(r[k]) for r in quiet for k in EVAL)
    assert not (tmp_path / "quiet" / "success.png").exists()
    assert not (tmp_path / "quiet" / "best.json").exists()

    def training_part(rows):
        return comparable([{k: v for k, v in r.items() if k not in EVAL} for r in rows])

    assert training_part(quiet) == training_part(read_rows(run / "metrics.csv"))


def test_eval_every_picks_the_epochs_and_always_the_last(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(
        training_loop,
        "evaluate_actor",
        lambda config, actor: (
            calls.append(1) or dict(zip(EVAL, (0.0, math.nan, 1.0, 100.0), strict=True))
        ),
    )
    rows = train(tiny(tmp_path, "every2", epochs=5, steps_per_epoch=20, eval_every=2)).rows
    evaluated = [int(r["epoch"]) for r in rows if not math.isnan(r["eval_success"])]
    assert evaluated == [1, 3, 4] and len(calls) == 3


def test_evaluation_seeds_never_coincide_with_training_seeds(tmp_path, monkeypatch):
    seen = []
    original = BatchedFlock.seed

    def spy(core, seed):
        seen.append((core.num_envs, seed))
        return original(core, seed)

    monkeypatch.setattr(BatchedFlock, "seed", spy)
    config = tiny(tmp_path, "seeds", epochs=1, eval_episodes=3, seed=5)
    train(config)
    training = {s for n, s in seen if n == 1}
    evaluation = {s for n, s in seen if n == 3}
    assert training == {5} and evaluation == {config.eval_seed}
    assert not set(config.eval_seeds) & set(config.training_seeds)
    workers = dataclasses.replace(config, workers=3)
    assert workers.training_seeds == (5, 1005, 2005, 3005)
    with pytest.raises(ValueError, match="eval_seed 2005 coincides with a training env seed"):
        dataclasses.replace(workers, eval_seed=2005)
    dataclasses.replace(workers, eval_seed=2005, eval_every=0)  # no evaluation, no clash


@pytest.mark.parametrize(
    "bad", [{"eval_every": -1}, {"eval_episodes": 0}, {"eval_seed": -3}, {"eval_every": 1.5}]
)
def test_bad_evaluation_settings_raise(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=f"TrainConfig.{name} must be (an int|a whole number)"):
        TrainConfig(**bad)


def test_mixed_populations_evaluate_every_size(tmp_path, monkeypatch):
    import flockzoo.evaluation.episodes as episodes

    sizes = []
    evaluate = episodes.evaluate

    def spy(policy, n_agents, **kwargs):
        sizes.append(n_agents)
        return evaluate(policy, n_agents=n_agents, **kwargs)

    monkeypatch.setattr(episodes, "evaluate", spy)
    config = tiny(tmp_path, "mix", epochs=1, agents=4, agents_mix=(9,), critic="grid",
                  env_options={"per_agent_reward": True})  # fmt: skip
    row = train(config).rows[0]
    assert sizes == [4, 9] and 0.0 <= row["eval_success"] <= 1.0


def evaluation_row(epoch, success, time, contacts, reward):
    return dict(zip(("epoch", *EVAL), (epoch, success, time, contacts, reward), strict=True))


@pytest.mark.parametrize(
    "rows, best",
    [
        ([(0.5, 30.0, 1.0, 190.0), (0.75, 60.0, 9.0, 110.0)], 1),  # success first
        ([(1.0, 50.0, 1.0, 190.0), (1.0, 45.0, 9.0, 110.0)], 1),  # then the faster
        ([(0.0, math.nan, 1.0, 100.0), (0.25, 90.0, 2.0, 100.0)], 1),  # no success is slowest
        ([(1.0, 50.0, 3.0, 190.0), (1.0, 50.0, 2.0, 110.0)], 1),  # then fewer contacts
        ([(1.0, 50.0, 2.0, 190.0), (1.0, 50.0, 2.0, 110.0)], 0),  # then the higher reward
        ([(1.0, 50.0, 2.0, 150.0), (1.0, 50.0, 2.0, 150.0)], 0),  # a full tie keeps the first
        ([(math.nan,) * 4, (0.0, math.nan, 5.0, 100.0)], 1),  # an epoch without evaluation
    ],
)
def test_the_best_order(rows, best):
    from flockzoo.training.selection import best_row

    full = [evaluation_row(e, *values) for e, values in enumerate(rows)]
    assert best_row(full)["epoch"] == best == expected_best(full)
    assert best_row([evaluation_row(0, *(math.nan,) * 4)]) is None


def test_success_plot_has_whole_epochs_and_marks_the_best():
    from flockzoo.training.logs import success_figure

    curve = [(0.0, math.nan), (0.5, 70.0), (1.0, 52.0), (1.0, 49.0)]
    rows = [evaluation_row(e, s, t, 1.0, 150.0) for e, (s, t) in enumerate(curve)]
    ax, right = success_figure(rows).axes
    assert all(float(t).is_integer() for t in ax.get_xticks())
    assert [line.get_label() for line in ax.get_legend().get_lines()][-1] == "best (epoch 3)"
    assert list(right.get_lines()[0].get_ydata()[1:]) == [70.0, 52.0, 49.0]
    assert success_figure([evaluation_row(0, *(math.nan,) * 4)]) is None
