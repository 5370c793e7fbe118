"""Checkpoints and replay chunks are data: no file runs code, a damaged file is refused with a
CheckpointError naming it, a run folder has one writer, and the CLI says so in one line."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pathlib
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from flockzoo import cli
from flockzoo.training import CheckpointError, TrainConfig, train
from flockzoo.training.checkpoint import (
    atomic_write,
    epoch_file,
    load_checkpoint,
    load_chunk,
    read_record,
    run_lock,
    upgrade_legacy_run,
    write_record,
)
from flockzoo.training.logs import QScale, curve_figures, read_rows
from flockzoo.training.loop import TrainingInterrupted
from flockzoo.training.policy import load_actor
from tests.training.interrupt import comparable
from tests.training.tiny import folder_digest, tiny

TINY_FLAGS = ["--agents", "9", "--steps-per-epoch", "40", "--update-every", "20",
              "--warmup-steps", "20", "--max-cycles", "30", "--no-progress"]  # fmt: skip


@pytest.fixture
def copy(tmp_path, finished_run) -> Path:
    run = tmp_path / "copy"
    shutil.copytree(finished_run, run)
    return run


class Evil:
    """Unpickling this creates ``marker``: what a hostile checkpoint would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def plant(path: Path, marker: Path, wrapped: bool) -> None:
    """Replace ``path`` with a hostile pickle: a bare ``torch.save`` (what older flockzoo
    versions wrote) or one inside a valid flockzoo header and checksum."""
    payload = {"epoch": 0, "config": "{}", "state": {"actor": Evil(marker)}}
    if wrapped:
        write_record(path, "checkpoint" if "checkpoints" in str(path) else "replay-chunk", payload)
    else:
        torch.save(payload, path)


def test_the_planted_files_are_hostile(tmp_path):
    """A plain unpickling of the planted file runs its code (so the tests below mean it)."""
    marker, path = tmp_path / "pwned", tmp_path / "evil.pt"
    plant(path, marker, wrapped=False)
    torch.load(path, weights_only=False)
    assert marker.exists()


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


PATHS = {
    "evaluate_file": (
        "checkpoints/epoch_0001.pt",
        lambda run: ["evaluate", "--checkpoint", str(epoch_file(run / "checkpoints", 1)),
                     "--episodes", "1", "--max-cycles", "5"],
    ),
    "evaluate_run": (
        "checkpoints/best.pt",
        lambda run: ["evaluate", "--checkpoint", str(run), "--episodes", "1", "--max-cycles", "5"],
    ),
    "evaluate_last": (
        "checkpoints/epoch_0001.pt",
        lambda run: ["evaluate", "--checkpoint", f"{run}:last", "--episodes", "1",
                     "--max-cycles", "5"],
    ),
    "resume_best": ("checkpoints/best.pt", lambda run: ["train", "--resume", str(run),
                                                       "--epochs", "3"]),
    "render": (
        "checkpoints/best.pt",
        lambda run: ["render", "--checkpoint", str(run), "--max-cycles", "5",
                     "--out", str(run.parent / "x.gif")],
    ),
    "resume_checkpoint": ("checkpoints/epoch_0001.pt", lambda run: ["train", "--resume", str(run),
                                                                   "--epochs", "3"]),
    "resume_chunk_of_a_finished_run": (
        "buffer/epoch_0000.pt", lambda run: ["train", "--resume", str(run), "--epochs", "3"]
    ),
    "init_actor": (
        "checkpoints/best.pt",
        lambda run: ["train", *TINY_FLAGS, "--epochs", "1", "--init-actor", str(run),
                     "--out", str(run.parent / "seeded")],
    ),
    "sweep": (
        "checkpoints/best.pt",
        lambda run: ["sweep", "--policies", "zero", "--checkpoint", f"ddpg={run}", "--seeds", "0",
                     "--episodes", "1", "--max-cycles", "5", "--no-plots", "--no-media",
                     "--out", str(run.parent / "sweep")],
    ),
}  # fmt: skip


@pytest.mark.parametrize("wrapped", [False, True], ids=["bare_pickle", "inside_a_valid_header"])
@pytest.mark.parametrize("name", list(PATHS))
def test_a_hostile_file_runs_nothing_on_any_cli_path(copy, tmp_path, capsys, name, wrapped):
    relative, argv = PATHS[name]
    marker = tmp_path / "pwned"
    plant(copy / relative, marker, wrapped)
    code, _, err = run_cli(argv(copy), capsys)
    assert not marker.exists()
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flockzoo: error: "), err
    assert str(copy / relative) in lines[0]
    if wrapped:
        assert "objects other than tensors and plain data" in lines[0]
    else:
        assert "older flockzoo" in lines[0]
        assert f"flockzoo upgrade-run {copy} --trust-pickle" in lines[0]


@pytest.mark.parametrize("wrapped", [False, True], ids=["bare_pickle", "inside_a_valid_header"])
def test_a_hostile_file_runs_nothing_through_the_library(copy, tmp_path, wrapped):
    marker = tmp_path / "pwned"
    checkpoint = epoch_file(copy / "checkpoints", 1)
    plant(checkpoint, marker, wrapped)
    for call in (lambda: load_actor(f"{copy}:last"), lambda: load_actor(checkpoint),
                 lambda: train(TrainConfig(), resume=copy, epochs=3)):  # fmt: skip
        with pytest.raises(CheckpointError, match=str(checkpoint)):
            call()
    best = copy / "checkpoints" / "best.pt"
    plant(best, marker, wrapped)
    with pytest.raises(CheckpointError, match=str(best)):
        load_actor(copy)
    plant(epoch_file(copy / "buffer", 1), marker, wrapped)
    with pytest.raises(CheckpointError, match="replay chunk"):
        load_chunk(epoch_file(copy / "buffer", 1), 1)
    assert not marker.exists()


def flip_bits(path: Path, count: int, seed: int = 0) -> None:
    data = bytearray(path.read_bytes())
    rng = random.Random(seed)
    for bit in rng.sample(range(len(data) * 8), count):
        data[bit // 8] ^= 1 << (bit % 8)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage",
    [
        lambda p: p.write_bytes(b""),
        lambda p: p.write_bytes(b"\0" * p.stat().st_size),
        lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
        lambda p: flip_bits(p, 200),
        lambda p: flip_bits(p, 1, seed=3),
        lambda p: p.write_bytes(b'{"format": "flockzoo-checkpoint/2", "kind": "checkpoint"}\n'),
    ],
    ids=["empty", "zeroed", "truncated", "200_bits_flipped", "one_bit_flipped", "bare_header"],
)
@pytest.mark.parametrize("folder", ["checkpoints", "buffer"])
def test_damaged_files_are_refused_on_resume_and_change_nothing(copy, damage, folder):
    path = epoch_file(copy / folder, 1)
    damage(path)
    before = folder_digest(copy)
    with pytest.raises(CheckpointError, match=str(path)):
        train(TrainConfig(), resume=copy, epochs=3)
    assert folder_digest(copy) == before
    if folder == "checkpoints":
        with pytest.raises(CheckpointError, match=str(path)):
            load_actor(f"{copy}:last")


@pytest.mark.parametrize(
    "damage",
    [lambda p: p.write_bytes(b""), lambda p: flip_bits(p, 1, seed=3)],
    ids=["empty", "one_bit_flipped"],
)
def test_a_damaged_best_checkpoint_is_refused_not_replaced(copy, damage):
    path = copy / "checkpoints" / "best.pt"
    damage(path)
    before = folder_digest(copy)
    for call in (lambda: train(TrainConfig(), resume=copy, epochs=3), lambda: load_actor(copy)):
        with pytest.raises(CheckpointError, match=str(path)):
            call()
    assert folder_digest(copy) == before


def test_header_announces_format_length_and_checksum(finished_run):
    path = epoch_file(finished_run / "checkpoints", 1)
    raw = path.read_bytes()
    header = json.loads(raw[: raw.index(b"\n")])
    body = raw[raw.index(b"\n") + 1 :]
    assert header["format"] == "flockzoo-checkpoint/2" and header["kind"] == "checkpoint"
    assert header["bytes"] == len(body)
    assert header["sha256"] == hashlib.sha256(body).hexdigest()
    assert "not a torch.load file" in header["read"]  # torch.load's own error names no reader
    assert "flockzoo.training.checkpoint.read_record(path, 'checkpoint')" in header["read"]
    with pytest.raises(Exception):  # noqa: B017 - torch's error, whatever its type
        torch.load(path, weights_only=True)


def test_generator_states_are_plain_data(finished_run):
    state = load_checkpoint(epoch_file(finished_run / "checkpoints", 1))["state"]
    env = state["rng"]["envs"][0]
    assert env["numpy"]["bit_generator"] == "PCG64" and isinstance(env["torch"], torch.Tensor)
    assert isinstance(state["rng"]["torch"], torch.Tensor)
    version, internal, _ = state["rng"]["python"]
    assert version == 3 and len(internal) == 625


def make_legacy(run: Path) -> None:
    """Rewrite a run as flockzoo wrote it before this format: bare torch.save pickles."""
    for path in sorted((run / "checkpoints").glob("epoch_*.pt")):
        payload = read_record(path, "checkpoint")
        for row in payload["state"]["rows"]:
            row["success_rate"] = row.pop("train_success")
            for key in ("eval_success", "eval_time_to_goal", "eval_contacts", "eval_reward"):
                del row[key]  # nor evaluated during training
        torch.save({"format": "flockzoo-ddpg-checkpoint/1", **payload}, path)
    for epoch, path in enumerate(sorted((run / "buffer").glob("epoch_*.pt"))):
        torch.save(load_chunk(path, epoch), path)
    (run / "checkpoints" / "best.pt").unlink()  # older versions kept no best checkpoint
    (run / "best.json").unlink()


def test_an_old_run_is_refused_then_converted_on_request(copy, finished_run, capsys):
    make_legacy(copy)
    code, _, err = run_cli(["evaluate", "--checkpoint", str(copy), "--episodes", "1"], capsys)
    assert code == 2 and "written by an older flockzoo" in err and "not loaded" in err
    with pytest.raises(CheckpointError, match="older flockzoo"):
        train(TrainConfig(), resume=copy)

    code, out, _ = run_cli(["upgrade-run", str(copy), "--trust-pickle"], capsys)
    assert code == 0 and "converted 4 files" in out
    assert upgrade_legacy_run(copy) == []  # nothing left to convert
    _, actor = load_actor(copy)  # no best checkpoint: the latest epoch
    _, reference = load_actor(f"{finished_run}:last")
    for key, value in reference.state_dict().items():
        assert torch.equal(actor.state_dict()[key], value)
    extended = train(TrainConfig(), resume=copy, epochs=3)
    assert [r["epoch"] for r in extended.rows] == [0, 1, 2]
    # the old epochs have no evaluation; the new one is evaluated and is the best
    assert [math.isnan(r["eval_success"]) for r in extended.rows] == [True, True, False]
    assert json.loads((copy / "best.json").read_text())["epoch"] == 2


def test_a_second_writer_is_refused_with_the_lock_and_pid(copy, capsys):
    with run_lock(copy) as lock:
        with pytest.raises(CheckpointError, match=rf"pid {os.getpid()}; lock file {lock}"):
            train(TrainConfig(), resume=copy, epochs=3)
        config = dataclasses.replace(TrainConfig.load(copy / "config.json"), out=str(copy))
        with pytest.raises(CheckpointError, match="being written by another flockzoo train"):
            train(config)
    assert (copy / ".lock").read_text() == ""  # released, pid cleared


HOLD_LOCK = """
import sys, time
from pathlib import Path
from flockzoo.training.checkpoint import run_lock
with run_lock(Path(sys.argv[1])):
    print("locked", flush=True)
    time.sleep(600)
"""


def test_the_lock_of_another_process_holds_and_dies_with_it(tmp_path, capsys):
    out = tmp_path / "shared"
    out.mkdir()
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(HOLD_LOCK), str(out)],
        stdout=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        code, _, err = run_cli(["train", *TINY_FLAGS, "--epochs", "1", "--out", str(out)], capsys)
        assert code == 2
        assert f"pid {holder.pid}; lock file {out / '.lock'}" in err
        assert not (out / "config.json").exists()  # the refused run wrote nothing
    finally:
        holder.kill()  # SIGKILL: no cleanup code runs, the kernel drops the lock
        holder.wait(timeout=30)
    code, _, _ = run_cli(["train", *TINY_FLAGS, "--epochs", "1", "--out", str(out)], capsys)
    assert code == 0 and epoch_file(out / "checkpoints", 0).is_file()


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "file.pt"
    write_record(path, "checkpoint", {"x": torch.ones(3)})
    before = path.read_bytes()

    def fail(handle):
        handle.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, fail)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.pt"]


def test_cli_errors_are_one_line_unless_traceback_is_asked(tmp_path, capsys):
    missing = tmp_path / "nothing"
    code, _, err = run_cli(["train", "--resume", str(missing)], capsys)
    assert code == 2 and err.count("\n") == 1
    assert err.startswith(f"flockzoo: error: {missing} is not a flockzoo run folder")
    code, _, err = run_cli(["train", "--epochs", "0", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "TrainConfig.epochs must be an int >= 1" in err and err.count("\n") == 1
    with pytest.raises(CheckpointError, match="not a flockzoo run folder"):
        cli.main(["--traceback", "train", "--resume", str(missing)])
    with pytest.raises(CheckpointError):
        cli.main(["train", "--resume", str(missing), "--traceback"])


def test_resume_refuses_flags_it_would_ignore(copy, capsys):
    code, _, err = run_cli(["train", "--resume", str(copy), "--agents", "4", "--seed", "3"], capsys)
    assert code == 2 and "--agents, --seed cannot be changed" in err


def test_resuming_a_finished_run_says_how_to_extend_it(copy, capsys):
    before = folder_digest(copy)
    code, out, _ = run_cli(["train", "--resume", str(copy)], capsys)
    assert code == 0
    assert f"{copy} is complete: 2 of 2 epochs" in out
    assert f"flockzoo train --resume {copy} --epochs N (N > 2)" in out
    assert folder_digest(copy) == before
    code, _, err = run_cli(["train", "--resume", str(copy), "--epochs", "2"], capsys)
    assert code == 2 and "already trained 2 epochs" in err


def test_epochs_extends_a_finished_run(copy, finished_run, capsys):
    code, out, _ = run_cli(["train", "--resume", str(copy), "--epochs", "3"], capsys)
    assert code == 0
    assert TrainConfig.load(copy / "config.json").epochs == 3
    rows = (copy / "metrics.csv").read_text().splitlines()
    assert len(rows) == 4
    assert rows[1:3] == (finished_run / "metrics.csv").read_text().splitlines()[1:3]
    assert epoch_file(copy / "checkpoints", 2).is_file()
    extended = read_rows(copy / "metrics.csv")
    assert not math.isnan(extended[2]["eval_success"])  # an extended run keeps evaluating
    assert [line.split()[0] for line in out.splitlines() if line[:5].strip().isdigit()] == ["2"]
    code, out, _ = run_cli(["train", "--resume", str(copy)], capsys)  # complete again, at 3
    assert "complete: 3 of 3 epochs" in out


def test_each_epoch_is_reported_as_it_ends(tmp_path, capsys):
    out = tmp_path / "live"
    seen = []

    def report(row):
        seen.append((int(row["epoch"]), epoch_file(out / "checkpoints", int(row["epoch"]))))
        assert seen[-1][1].is_file()  # its checkpoint is already written
        assert not epoch_file(out / "checkpoints", int(row["epoch"]) + 1).exists()

    train(tiny(tmp_path, "live"), on_epoch=report)
    assert [e for e, _ in seen] == [0, 1]
    code, text, _ = run_cli(["train", *TINY_FLAGS, "--epochs", "2", "--out", str(tmp_path / "c")],
                            capsys)  # fmt: skip
    assert code == 0
    lines = text.splitlines()
    header = [i for i, line in enumerate(lines) if line.split()[:1] == ["epoch"]]
    assert len(header) == 1 and "train_success" in lines[header[0]]
    assert any("train_success: training episodes (with exploration noise)" in " ".join(lines)
               for _ in [0])  # fmt: skip
    body = lines[header[0] + 1 : header[0] + 3]
    assert [line.split()[0] for line in body] == ["0", "1"]
    assert body[0].split()[7:9] == ["0.00", "(0/1)"]  # one 30-step episode per epoch, no goal
    assert "eval_success" in lines[header[0]] and body[0].split()[9] in ("0.00*", "1.00*")


def test_metrics_name_the_training_success_honestly(finished_run):
    header = (finished_run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "train_success" in header and "success_rate" not in header and "episodes" in header


def test_ctrl_c_in_the_cli_prints_the_resume_command_and_resume_finishes(tmp_path, monkeypatch,
                                                                          capsys):  # fmt: skip
    from flockzoo.training import loop

    out = tmp_path / "stopped"
    original = loop.save_checkpoint

    def save_then_stop(run, epoch, cfg, state):
        path = original(run, epoch, cfg, state)
        if epoch == 0:
            raise KeyboardInterrupt
        return path

    monkeypatch.setattr(loop, "save_checkpoint", save_then_stop)
    code, _, err = run_cli(["train", *TINY_FLAGS, "--epochs", "2", "--out", str(out)], capsys)
    monkeypatch.undo()
    assert code == 130
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == [
        f"flockzoo: interrupted; epochs 0-0 are saved in {out}. Continue with: "
        f"flockzoo train --resume {out}"
    ]
    code, _, _ = run_cli(["train", "--resume", str(out)], capsys)
    assert code == 0
    reference = train(tiny(tmp_path, "reference"))
    resumed = train(TrainConfig(), resume=out)  # complete: returns the saved rows
    assert comparable(resumed.rows) == comparable(reference.rows)


def test_interrupted_library_run_names_its_last_saved_epoch(tmp_path):
    config = tiny(tmp_path, "lib", epochs=3)

    def stop(row):
        if row["epoch"] == 1:
            raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted) as caught:
        train(config, on_epoch=stop)
    assert caught.value.epoch == 1
    assert caught.value.resume_command == f"flockzoo train --resume {config.out}"
    assert not (Path(config.out) / ".lock").read_text()  # the lock went with the run


def test_resume_of_a_run_stopped_before_its_first_epoch_starts_it(tmp_path):
    config = tiny(tmp_path, "early", epochs=1)
    train(config)
    shutil.rmtree(Path(config.out) / "checkpoints")  # as if stopped during epoch 0
    result = train(TrainConfig(), resume=config.out)
    assert [r["epoch"] for r in result.rows] == [0]


CLI_WITH_CTRL_C = (
    "import signal, sys\n"
    "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})\n"
    "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
    "from flockzoo.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)
"""`python -m flockzoo.cli`, except that Ctrl-C starts as Python's default whatever this test
process passes on. An ignored SIGINT is inherited by every child, and a shell ignores it for a
job it starts in the background (`.ci/run &`): the run below then ignored the signal and
finished (exit 0), twice this way. The test process's state is in the failure message."""


def _sigint_state() -> str:
    blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    return f"test process: SIGINT blocked={blocked}, handler={signal.getsignal(signal.SIGINT)!r}"


@pytest.mark.slow
def test_a_real_sigint_prints_one_line_and_leaves_the_run_resumable(tmp_path):
    run = tmp_path / "sig"
    argv = [sys.executable, "-c", CLI_WITH_CTRL_C, "train", *TINY_FLAGS, "--epochs", "200",
            "--out", str(run)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.getcwd(), "NUMBA_NUM_THREADS": "1"}
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=env)  # fmt: skip
    deadline = time.monotonic() + 240
    while not epoch_file(run / "checkpoints", 1).exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, f"{_sigint_state()}; the run printed: {err[-2000:]}"
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].endswith(f"Continue with: flockzoo train --resume {run}")
    last = int(lines[0].split("epochs 0-")[1].split()[0])
    payload = load_checkpoint(epoch_file(run / "checkpoints", last))
    assert payload["epoch"] == last
    for epoch in range(last + 1):
        load_chunk(epoch_file(run / "buffer", epoch), epoch)


def test_training_plots_have_whole_epochs_fitted_axes_and_the_q_scale():
    rows = [{"epoch": e, "reward": 100.0 + e, "q_value": 5.0 + 0.5 * e} for e in range(3)]
    scale = QScale(gamma=0.9, reward_scale=0.01)
    figures = curve_figures(rows, reward_cap=200.0, q_scale=scale)
    reward_ax = figures["reward.png"].axes[0]
    ticks = [t for t in reward_ax.get_xticks() if -0.5 <= t <= 2.5]
    assert ticks == [0, 1, 2]
    low, high = reward_ax.get_ylim()
    assert 95 < low < 100 and 102 < high < 110  # fitted to the data, not stretched to 200
    legend = [t.get_text() for t in reward_ax.get_legend().get_texts()]
    assert legend == ["reward cap: 200 (off scale, above)"]
    q_ax = figures["q_value.png"].axes[0]
    label = " ".join(q_ax.get_ylabel().split())  # the label may be wrapped to fit the figure
    assert "x 0.01" in label and "gamma 0.9" in label and "Q = 0.1 per unit" in label
    assert scale.steady(200.0) == pytest.approx(20.0)
    near = [{"epoch": e, "reward": 190.0 + e, "q_value": 19.0} for e in range(2)]
    ax = curve_figures(near, 200.0, scale)["reward.png"].axes[0]
    assert ax.get_ylim()[1] > 200.0  # a cap close to the data is drawn within the axes


@pytest.mark.parametrize("planted", ["symlink", "hardlink", "fifo"])
def test_a_planted_lock_file_is_refused_and_its_target_left_intact(copy, tmp_path, capsys, planted):
    user_file = tmp_path / "thesis.txt"
    user_file.write_text("years of work\n")
    lock = copy / ".lock"
    lock.unlink(missing_ok=True)
    if planted == "symlink":
        lock.symlink_to(user_file)
    elif planted == "hardlink":
        os.link(user_file, lock)
    else:
        os.mkfifo(lock)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / ".lock").symlink_to(user_file)
    calls = [
        ["train", "--resume", str(copy), "--epochs", "3"],
        ["upgrade-run", str(copy), "--trust-pickle"],
        ["train", *TINY_FLAGS, "--epochs", "1", "--out", str(fresh)],
    ]
    for argv in calls:
        code, _, err = run_cli(argv, capsys)
        assert code == 2 and err.count("\n") == 1, argv
        assert "lock file" in err and "is not one flockzoo wrote" in err, argv
    with pytest.raises(CheckpointError, match="is not one flockzoo wrote"):
        with run_lock(copy):
            pass
    assert user_file.read_text() == "years of work\n"
    assert not (fresh / "config.json").exists()


def test_train_out_refuses_a_folder_that_is_not_a_run_and_writes_nothing(tmp_path, capsys):
    project = tmp_path / "project"
    project.mkdir()
    (project / "config.json").write_text('{"my": "settings"}')
    (project / "metrics.csv").write_text("mine\n")
    before = folder_digest(project)
    for out in (project, Path("/")):
        code, _, err = run_cli(["train", *TINY_FLAGS, "--epochs", "1", "--out", str(out)], capsys)
        assert code == 2 and err.count("\n") == 1
        assert f"--out {out} is a folder that is not empty and not a flockzoo run" in err
    assert folder_digest(project) == before and not (project / ".lock").exists()
    afile = tmp_path / "notes.txt"
    afile.write_text("x")
    code, _, err = run_cli(["train", *TINY_FLAGS, "--out", str(afile)], capsys)
    assert code == 2 and f"--out {afile} is a file, not a folder" in err
    assert afile.read_text() == "x"
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, _ = run_cli(["train", *TINY_FLAGS, "--epochs", "1", "--out", str(empty)], capsys)
    assert code == 0 and (empty / "config.json").is_file()


def _resigned(path: Path, edit) -> None:
    """Rewrite the checkpoint `path` with `edit(payload)` applied and a valid checksum: what a
    careless tool (or an attacker) writes."""
    payload = read_record(path, "checkpoint")
    edit(payload)
    write_record(path, "checkpoint", payload)


def _set(key, value):
    def edit(payload):
        target, *rest = key.split(".")
        if not rest:
            payload[target] = value
        else:
            payload[target][rest[0]] = value

    return edit


@pytest.mark.parametrize(
    "edit",
    [
        _set("epoch", -5),
        _set("epoch", 7),
        _set("epoch", "1"),
        _set("epoch", True),
        _set("epoch", 0),  # the file name says 1
        _set("state.actor", [1, 2]),
        _set("state.frames", -1),
        _set("state.wall_time", math.nan),
        _set("state.rows", [{"epoch": "x"}, {"epoch": 1}]),
        _set("state.rows", [{"epoch": 0}]),
        _set("config", "[" * 100_000 + "]" * 100_000),
        _set("config", "1" * 5000),
    ],
    ids=["negative_epoch", "epoch_past_the_budget", "epoch_a_string", "epoch_a_bool",
         "epoch_not_the_file_name", "actor_a_list", "negative_frames", "nan_wall_time",
         "row_epoch_a_string", "rows_missing", "deep_json_config", "5000_digit_config"],
)  # fmt: skip
def test_a_checksummed_checkpoint_with_invalid_fields_is_refused_naming_it(copy, capsys, edit):
    path = epoch_file(copy / "checkpoints", 1)
    _resigned(path, edit)
    before = folder_digest(copy)
    with pytest.raises(CheckpointError, match=f"checkpoint {path}"):
        train(TrainConfig(), resume=copy, epochs=3)
    code, _, err = run_cli(["train", "--resume", str(copy), "--epochs", "3"], capsys)
    assert code == 2 and err.count("\n") == 1 and str(path) in err
    assert folder_digest(copy) == before


def test_run_files_that_are_fifos_devices_or_huge_are_refused_before_reading(copy, monkeypatch):
    from flockzoo.training import checkpoint

    config = copy / "config.json"
    saved = config.read_bytes()
    config.unlink()
    os.mkfifo(config)
    with pytest.raises(CheckpointError, match=f"{config}: not a regular file"):
        train(TrainConfig(), resume=copy, epochs=3)
    config.unlink()
    config.write_bytes(saved)
    best = copy / "checkpoints" / "best.pt"
    best.unlink()
    best.symlink_to("/dev/zero")
    with pytest.raises(CheckpointError, match=f"{best}: not a regular file"):
        load_actor(copy)
    best.unlink()
    with open(best, "wb") as handle:  # sparse: no disk used, 1 byte over the limit
        handle.truncate(checkpoint.MAX_RECORD_BYTES["checkpoint"] + 1)
    with pytest.raises(CheckpointError, match=f"{best}: .* larger than"):
        load_actor(copy)


def test_a_checkpoint_selector_that_is_not_an_ascii_number_is_a_clear_error(copy, capsys):
    code, _, err = run_cli(["evaluate", "--checkpoint", f"{copy}:²", "--episodes", "1"], capsys)
    assert code == 2 and err.count("\n") == 1 and f"checkpoint {copy}:² does not exist" in err


@pytest.mark.parametrize("how", ["cli", "library"])
def test_resume_finishes_the_bookkeeping_an_interrupted_final_epoch_left_undone(
    copy, finished_run, capsys, how
):
    # a kill after the last checkpoint was renamed into place, before best/CSV/plots
    (copy / "checkpoints" / "best.pt").unlink()
    (copy / "best.json").unlink()
    csv_lines = (copy / "metrics.csv").read_text().splitlines(keepends=True)
    (copy / "metrics.csv").write_text("".join(csv_lines[:-1]))
    (copy / "reward.png").unlink()
    old = epoch_file(copy / "checkpoints", 0).stat().st_mtime
    os.utime(copy / "q_value.png", (old, old))
    if how == "cli":
        code, out, _ = run_cli(["train", "--resume", str(copy)], capsys)
        assert code == 0 and "is complete" in out
    else:
        with pytest.warns(UserWarning, match="already finished"):
            train(TrainConfig(), resume=copy)
    done = folder_digest(finished_run)
    repaired = folder_digest(copy)
    for name in ("metrics.csv", "best.json", "checkpoints/best.pt"):
        assert repaired[name] == done[name], name
    assert (copy / "reward.png").is_file()
    assert (copy / "q_value.png").stat().st_mtime > old
    before = folder_digest(copy)
    run_cli(["train", "--resume", str(copy)], capsys)
    assert folder_digest(copy) == before  # nothing left to repair: nothing rewritten


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda t: t.double() if t.is_floating_point() else t, "is torch.float64 of rows"),
        (lambda t: t[:, :1] if t.dim() > 2 else t, "of rows"),
    ],
    ids=["float64", "wrong_shape"],
)
@pytest.mark.parametrize("epoch", [0, 1])
def test_a_checksummed_replay_chunk_of_another_dtype_or_shape_is_refused_naming_it(
    copy, capsys, edit, says, epoch
):
    path = epoch_file(copy / "buffer", epoch)
    payload = read_record(path, "replay-chunk")
    payload["tensors"] = [edit(t) for t in payload["tensors"]]
    write_record(path, "replay-chunk", payload)
    before = folder_digest(copy)
    with pytest.raises(CheckpointError, match=f"replay chunk {path} is malformed: .*{says}"):
        train(TrainConfig(), resume=copy, epochs=3)
    code, _, err = run_cli(["train", "--resume", str(copy), "--epochs", "3"], capsys)
    assert code == 2 and err.count("\n") == 1 and str(path) in err
    assert folder_digest(copy) == before


def _nan_actor(payload):
    actor = payload["state"]["actor"]
    key = next(k for k, v in actor.items() if v.is_floating_point())
    actor[key] = torch.full_like(actor[key], math.nan)


@pytest.mark.parametrize("which", ["best.pt", "epoch_0001.pt"])
def test_nan_actor_weights_are_refused_naming_the_file_not_as_a_later_action(copy, capsys, which):
    path = copy / "checkpoints" / which
    _resigned(path, _nan_actor)
    with pytest.raises(CheckpointError, match=f"checkpoint {path} .*NaN or inf weights"):
        load_actor(path)
    code, _, err = run_cli(["evaluate", "--checkpoint", str(path), "--episodes", "1",
                            "--max-cycles", "5"], capsys)  # fmt: skip
    assert code == 2 and err.count("\n") == 1 and "NaN or inf weights" in err
    assert str(path) in err and "not finite" not in err


def test_evaluate_says_which_checkpoint_epoch_and_critic_it_loaded(finished_run, capsys):
    for source, file, epoch in [
        (str(finished_run), finished_run / "checkpoints" / "best.pt",
         read_record(finished_run / "checkpoints" / "best.pt", "checkpoint")["epoch"]),
        (f"{finished_run}:0", epoch_file(finished_run / "checkpoints", 0), 0),
    ]:  # fmt: skip
        code, out, _ = run_cli(["evaluate", "--checkpoint", source, "--episodes", "1",
                                "--max-cycles", "5"], capsys)  # fmt: skip
        assert code == 0
        assert out.splitlines()[0] == f"loaded {file}: epoch {epoch}, critic centralized", out
