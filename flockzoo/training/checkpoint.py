"""Run folders and checkpoints: data files with a checksum, written atomically under a lock.

A run folder holds `config.json`, `metrics.csv`, `reward.png` / `q_value.png`,
`checkpoints/epoch_XXXX.pt` (networks, targets, optimizers, exploration noise, every random
generator, the env's generators) and `buffer/epoch_XXXX.pt` (the transitions added in that
epoch, so the replay buffer is rebuilt exactly on resume without rewriting it every epoch).

**Files are data.** Each file is one JSON header line followed by a `torch.save` payload:

```text
{"format": "flockzoo-checkpoint/2", "kind": "checkpoint", "bytes": N, "sha256": "...",
 "read": "not a torch.load file: ... read it with flockzoo.training.checkpoint.read_record"}\\n
<N bytes: torch.save of tensors in plain dicts, lists, tuples, numbers and strings>
```

Loading reads the header, checks the payload's length and SHA-256 (a truncated, zeroed or
bit-flipped file is refused before anything is parsed) and only then reads the payload with
`torch.load(weights_only=True)`: torch's restricted unpickler, which rebuilds tensors and
plain containers and refuses every other object, so a file cannot run code. Why this and not
safetensors: the training state is nested (optimizer state dicts keyed by int, the Python
generator's state tuple, the env's 128-bit PCG64 state), which the weights-only unpickler
restores exactly as saved, while safetensors holds one flat dict of tensors and would need a
JSON side channel with type tags for the rest. Replay chunks are stored as plain dicts (key
paths, tensors, batch sizes) and rebuilt into TensorDicts here, never unpickled as objects.
Needs torch >= 2.6 (earlier `weights_only` loaders had a code-execution bypass,
CVE-2025-32434).

Files from flockzoo versions before this format are pickles (`torch.save` of arbitrary
objects); they are refused with a message, never unpickled. A user who trusts such a run can
convert it once with `flockzoo upgrade-run RUN_DIR --trust-pickle`.

**One writer per run folder.** [`run_lock`][flockzoo.training.checkpoint.run_lock] holds an
exclusive `fcntl.flock` on `RUN/.lock` (with the holder's pid in it) while a run trains; the kernel
releases it when the process exits, however it exits. Temporary files are unique per process
(`tempfile.mkstemp` in the target's folder) and renamed into place with `os.replace`.

**No file outside the run is touched.** Files are created exclusively (`O_EXCL`) and replaced
by renaming, which replaces a symbolic link itself, never its target; the lock file is opened
without following links (`O_NOFOLLOW`), and one that is a link, a hard link to another file or
not a regular file is refused before it is written, so a `RUN/.lock` planted as a link to a
user's file cannot truncate it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import pickle
import re
import stat
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from flockzoo._files import FileRefused, read_bytes, read_text
from flockzoo.training.config import TrainConfig

if TYPE_CHECKING:  # the train extra: load_chunk imports it where it is used
    from tensordict import TensorDict, TensorDictBase

FORMAT = "flockzoo-checkpoint/2"
"""Format tag in every file's header (checkpoints and replay chunks)."""
LOCK_NAME = ".lock"
RESUMABLE_FIELDS = ("epochs", "progress")
"""Config fields a resumed run may change: the epoch budget (to extend a run) and the bar."""
_EPOCH_FILE = re.compile(r"epoch_(\d{4,})\.pt$")
_MAX_HEADER = 4096
MAX_RECORD_BYTES = {"checkpoint": 2**30, "replay-chunk": 8 * 2**30}
"""Largest file read of each kind [bytes]: 1 GiB for a checkpoint (networks, optimizers and
generators; the paper's n = 100 run's is a few MB), 8 GiB for one epoch's replay chunk. A larger
file (a sparse file, a wrong path) is refused before it is read."""
MAX_CONFIG_BYTES = 2**20
NETWORKS = ("actor", "critic", "actor_target", "critic_target")
"""The networks a checkpoint's state holds, each under its own name
([`Learner.state_dict`][flockzoo.training.update.Learner.state_dict])."""
_LOSS_PREFIXES = {
    "value_network_params": "critic",
    "target_actor_network_params": "actor_target",
    "target_value_network_params": "critic_target",
}
"""The networks in the `loss` entry of older checkpoints: DDPGLoss's name -> today's."""
"""Largest `config.json` read [bytes] (1 MiB; a run's is about 3 kB)."""
_UPGRADE = "flockzoo upgrade-run RUN_DIR --trust-pickle"
READ_HINT = (
    "not a torch.load file: this JSON line precedes a checksummed torch.save payload; read it "
    "with flockzoo.training.checkpoint.read_record(path, {kind!r}) (or load_checkpoint / "
    "load_actor for a checkpoint)"
)
"""What each file's header says about reading it: `torch.load` fails on the header line with
an error that does not name flockzoo, so `head -1 FILE` tells how."""


class CheckpointError(RuntimeError):
    """A checkpoint or run folder that cannot be used; the message says why and where."""


def epoch_file(folder: Path, epoch: int) -> Path:
    return folder / f"epoch_{epoch:04d}.pt"


# --- atomic, checksummed files -----------------------------------------------------------


def atomic_write(path: Path, write: Callable[[io.BufferedWriter], object]) -> None:
    """Call `write(handle)` on a temporary file unique to this process, then rename it to
    `path`: a crash leaves either the old file or the new one, never half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a run folder is shared as usual
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_record(path: Path, kind: str, payload: Any) -> None:
    """Write `payload` (tensors in plain containers) as a checksummed `kind` file."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    header = {
        "format": FORMAT,
        "kind": kind,
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
        "read": READ_HINT.format(kind=kind),
    }
    line = (json.dumps(header, sort_keys=True) + "\n").encode()

    def write(handle: io.BufferedWriter) -> None:
        handle.write(line)
        handle.write(data)

    atomic_write(path, write)


def _legacy(path: Path, what: str) -> CheckpointError:
    run = path.parent.parent
    command = _UPGRADE.replace("RUN_DIR", str(run)) if (run / "config.json").is_file() else _UPGRADE
    return CheckpointError(
        f"{what} {path} was written by an older flockzoo: it is a pickle, and it is not loaded "
        f"because unpickling a file can run code. If you trust this run, convert it once with: "
        f"{command}"
    )


def read_record(path: Path, kind: str, what: str | None = None) -> Any:
    """The payload of a `kind` file written by
    [`write_record`][flockzoo.training.checkpoint.write_record], after checking its header, length
    and checksum; anything else raises [`CheckpointError`][flockzoo.training.CheckpointError] naming
    it."""
    what = what or kind
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{what} {path} does not exist")
    try:
        raw = read_bytes(path, MAX_RECORD_BYTES.get(kind, 2**30))
    except FileRefused as error:
        raise CheckpointError(f"{what} {error}") from None
    except OSError as error:
        raise CheckpointError(f"{what} {path} is unreadable: {error}") from error
    if raw[:2] == b"PK" or raw[:1] == b"\x80":  # a torch zip archive or a bare pickle
        raise _legacy(path, what)
    end = raw.find(b"\n", 0, _MAX_HEADER)
    try:
        header = json.loads(raw[:end]) if end > 0 else None
    except (UnicodeDecodeError, json.JSONDecodeError):
        header = None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        state = "empty" if not raw else "zeroed" if not raw.strip(b"\x00") else "not one"
        raise CheckpointError(
            f"{what} {path} is not a flockzoo {kind} file ({state}: no {FORMAT} header); it is "
            "corrupt, truncated or another kind of file"
        )
    if header.get("kind") != kind:
        raise CheckpointError(f"{what} {path} is a {header.get('kind')!r} file, not a {kind}")
    data = raw[end + 1 :]
    if len(data) != header.get("bytes"):
        raise CheckpointError(
            f"{what} {path} is truncated or corrupt: its header announces {header.get('bytes')} "
            f"bytes, the file holds {len(data)}"
        )
    if hashlib.sha256(data).hexdigest() != header.get("sha256"):
        raise CheckpointError(
            f"{what} {path} is corrupt: its SHA-256 does not match the one in its header"
        )
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        raise CheckpointError(
            f"{what} {path} holds objects other than tensors and plain data; refused (loaded "
            f"weights-only, nothing in it was run): {str(error).splitlines()[0]}"
        ) from error
    except Exception as error:  # any parse failure is a corrupt file
        raise CheckpointError(f"{what} {path} is corrupt or unreadable: {error}") from error


# --- checkpoints -------------------------------------------------------------------------


def save_checkpoint(run: Path, epoch: int, config: TrainConfig, state: dict[str, Any]) -> Path:
    """Write `checkpoints/epoch_XXXX.pt` with the config it belongs to."""
    payload = {"epoch": epoch, "config": config.to_json(), "state": state}
    path = epoch_file(run / "checkpoints", epoch)
    write_record(path, "checkpoint", payload)
    return path


def latest_epoch(run: Path) -> int | None:
    """Highest epoch with a checkpoint file, or None."""
    folder = Path(run) / "checkpoints"
    epochs = [
        int(m.group(1)) for p in folder.glob("epoch_*.pt") if (m := _EPOCH_FILE.search(p.name))
    ]
    return max(epochs) if epochs else None


def load_checkpoint(path: Path, config: TrainConfig | None = None) -> dict[str, Any]:
    """Load and validate a checkpoint; `config` must match the one it was saved with (up to
    [`RESUMABLE_FIELDS`][flockzoo.training.checkpoint.RESUMABLE_FIELDS]). The result has `epoch`,
    `config` (its JSON) and `state`."""
    path = Path(path)
    payload = read_record(path, "checkpoint")
    if not isinstance(payload, dict) or not {"epoch", "config", "state"} <= payload.keys():
        raise CheckpointError(f"checkpoint {path} lacks its epoch, config or state")
    if not isinstance(payload["state"], dict):
        raise CheckpointError(f"checkpoint {path} has a malformed state (not a dict)")
    payload["state"] = migrate_state(payload["state"], path)
    try:
        saved = TrainConfig.from_json(payload["config"])
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as error:
        raise CheckpointError(f"checkpoint {path} holds an invalid run config: {error}") from error
    _check_payload(path, payload["epoch"], saved, payload["state"])
    if config is not None:
        ours = dataclasses.replace(config, **{k: getattr(saved, k) for k in RESUMABLE_FIELDS})
        if ours != saved:
            diff = sorted(
                k for k in saved.__dataclass_fields__ if getattr(saved, k) != getattr(ours, k)
            )
            raise CheckpointError(
                f"checkpoint {path} belongs to a different run configuration "
                f"(differs in {diff}); resume with the run's own config.json"
            )
    return payload


def _check_payload(path: Path, epoch: object, config: TrainConfig, state: dict) -> None:
    """Refuse (`CheckpointError` naming `path`) a checkpoint whose fields are out of range or of
    the wrong type, even with a valid checksum: its epoch (a whole number within the run's
    budget, the one in an `epoch_NNNN.pt` file name), the actor's weights, the counters and the
    rows (one per epoch up to this one)."""

    def refuse(what: str) -> CheckpointError:
        return CheckpointError(f"checkpoint {path} is malformed: {what}")

    if type(epoch) is not int or not 0 <= epoch < config.epochs:
        raise refuse(f"epoch {epoch!r} is not a whole number in [0, {config.epochs})")
    match = _EPOCH_FILE.search(path.name)
    if match is not None and int(match.group(1)) != epoch:
        raise refuse(f"it holds epoch {epoch}, its file name says {int(match.group(1))}")
    for name in NETWORKS:
        weights = state.get(name)
        if name in state and not _named_tensors(weights):
            raise refuse(f"state.{name} is not a dict of named tensors")
    actor = state.get("actor")
    for key, tensor in (actor or {}).items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise refuse(f"state.actor {key} holds NaN or inf weights")
    for key in ("updates", "frames"):
        if key in state and (type(state[key]) is not int or state[key] < 0):
            raise refuse(f"state.{key} {state[key]!r} is not a whole number >= 0")
    wall = state.get("wall_time", 0.0)
    if not _number(wall) or not 0 <= wall < float("inf"):
        raise refuse(f"state.wall_time {wall!r} is not a finite number >= 0")
    if "rows" in state:
        rows = state["rows"]
        if not isinstance(rows, list) or len(rows) != epoch + 1:
            raise refuse(f"state.rows is not a list of {epoch + 1} rows (one per epoch)")
        for index, row in enumerate(rows):
            if not (
                isinstance(row, dict)
                and all(isinstance(k, str) and _number(v) for k, v in row.items())
            ):
                raise refuse(f"state.rows[{index}] is not a row of numbers")
            if row.get("epoch") != index:
                raise refuse(f"state.rows[{index}] is epoch {row.get('epoch')!r}, not {index}")


def _named_tensors(value: object) -> bool:
    return isinstance(value, dict) and all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in value.items()
    )


def migrate_state(state: dict[str, Any], path: Path) -> dict[str, Any]:
    """`state` (a checkpoint's) in today's layout: one entry per network,
    [`NETWORKS`][flockzoo.training.checkpoint.NETWORKS], each the state dict of its
    `TensorDictModule` (keys `module.<parameter>`).

    Checkpoints written while the trainer built TorchRL's `DDPGLoss` keep the critic and both
    targets in one `loss` entry, that loss's state dict: `value_network_params.module.*` (the
    critic), `target_actor_network_params.module.*`, `target_value_network_params.module.*`,
    `actor_network_params.module.*` (the actor again, the same tensors as `actor`) and
    `_value_estimator.gamma` (the config's gamma). The three networks are taken out under
    their own names; the copy of the actor and gamma are dropped. A state without `loss` is
    returned unchanged (the optimizers' states need no change: their parameters are the same
    tensors in the same order).

    Raises:
        CheckpointError: the `loss` entry holds a key of neither kind (naming `path`).
    """
    if "loss" not in state:
        return state
    loss = state["loss"]
    if not _named_tensors(loss):
        raise CheckpointError(
            f"checkpoint {path} is malformed: state.loss is not a dict of tensors"
        )
    networks: dict[str, dict[str, torch.Tensor]] = {name: {} for name in _LOSS_PREFIXES.values()}
    for key, tensor in loss.items():
        prefix, _, name = key.partition(".")
        if prefix in _LOSS_PREFIXES:
            networks[_LOSS_PREFIXES[prefix]][name] = tensor
        elif prefix not in ("actor_network_params", "_value_estimator"):
            raise CheckpointError(
                f"checkpoint {path} is malformed: state.loss holds {key!r}, which is not a "
                "network parameter of TorchRL's DDPGLoss"
            )
    migrated = {k: v for k, v in state.items() if k != "loss"}
    return {**migrated, **networks}


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def load_run_config(run: Path) -> TrainConfig:
    """The config a run folder was started with (or extended to)."""
    path = Path(run) / "config.json"
    if not path.exists():
        raise CheckpointError(f"{run} is not a flockzoo run folder (no config.json)")
    try:
        return TrainConfig.from_json(read_text(path, MAX_CONFIG_BYTES))
    except FileRefused as error:
        raise CheckpointError(f"run config {error}") from None
    except OSError as error:
        raise CheckpointError(f"run config {path} is unreadable: {error}") from error
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as error:
        raise CheckpointError(f"{path} is not a valid run config: {error}") from error


def check_new_run_folder(run: Path) -> None:
    """Refuse (`CheckpointError`) to start a run in `run` unless it is new, empty or already a
    flockzoo run folder (a valid `config.json`): training writes `config.json`, `metrics.csv`,
    `best.json` and plots there, which would overwrite a user's files of those names."""
    run = Path(run)
    if run.exists() and not run.is_dir():
        raise CheckpointError(f"--out {run} is a file, not a folder; give a folder for the run")
    if not run.is_dir() or not any(p.name != LOCK_NAME for p in run.iterdir()):
        return
    with contextlib.suppress(CheckpointError):
        load_run_config(run)
        return
    raise CheckpointError(
        f"--out {run} is a folder that is not empty and not a flockzoo run (no valid "
        "config.json); training would overwrite its files, so nothing was written: choose a "
        "new or empty folder"
    )


def write_run_config(run: Path, config: TrainConfig) -> None:
    atomic_write(Path(run) / "config.json", lambda h: h.write(config.to_json().encode()))


# --- replay chunks -----------------------------------------------------------------------


def save_chunk(path: Path, epoch: int, transitions: TensorDictBase) -> None:
    """Write one epoch's transitions (a TensorDict) as plain key paths, tensors and the
    batch size of every nested TensorDict."""
    nodes: list[list[Any]] = [[[], list(transitions.batch_size)]]  # [key path, batch size]
    keys: list[list[str]] = []
    tensors: list[torch.Tensor] = []
    for key, value in transitions.items(include_nested=True):
        key_path = [key] if isinstance(key, str) else list(key)
        if isinstance(value, torch.Tensor):
            keys.append(key_path)
            tensors.append(value)
        elif hasattr(value, "batch_size"):
            nodes.append([key_path, list(value.batch_size)])
        else:
            raise TypeError(f"replay chunk entry {key_path} is neither a tensor nor a TensorDict")
    payload = {"epoch": epoch, "nodes": nodes, "keys": keys, "tensors": tensors}
    write_record(path, "replay-chunk", payload)


def load_chunk(path: Path, epoch: int) -> TensorDict:
    """The TensorDict [`save_chunk`][flockzoo.training.checkpoint.save_chunk] wrote for `epoch`."""
    from tensordict import TensorDict

    payload = read_record(path, "replay-chunk", "replay chunk")
    try:
        if payload["epoch"] != epoch:
            raise ValueError(f"it holds epoch {payload['epoch']}, expected {epoch}")
        (_, batch), *nested = payload["nodes"]
        chunk = TensorDict({}, batch_size=batch)
        for key, size in nested:
            chunk.set(tuple(key), TensorDict({}, batch_size=size))
        for key, tensor in zip(payload["keys"], payload["tensors"], strict=True):
            chunk.set(tuple(key), tensor)
    except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as error:
        raise CheckpointError(f"replay chunk {path} is malformed: {error}") from error
    return chunk


# --- the run lock ------------------------------------------------------------------------


@contextlib.contextmanager
def run_lock(run: Path) -> Iterator[Path]:
    """Hold `RUN/.lock` exclusively while the block runs; another holder -> CheckpointError
    naming the lock file and the holder's pid. The lock dies with the process."""
    path = Path(run) / LOCK_NAME
    fd = _open_lock(path)
    try:
        _lock(fd)
    except OSError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise CheckpointError(
            f"{run} is being written by another flockzoo train (pid {holder}; lock file {path}); "
            "wait for it to finish, stop it, or choose another --out"
        ) from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
        os.close(fd)  # closing the descriptor releases the lock


def _open_lock(path: Path) -> int:
    """A descriptor of the lock file `path`: created exclusively, or the existing one if it is
    a regular file with no other name (never a link's target)."""
    flags = os.O_RDWR | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
    try:
        return os.open(path, flags | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        pass
    refused = CheckpointError(
        f"lock file {path} is not one flockzoo wrote (a symbolic link, a hard link to another "
        "file, or not a regular file); it is left alone and the run is not started: remove it "
        "if the folder is yours"
    )
    try:
        fd = os.open(path, flags | getattr(os, "O_NONBLOCK", 0))
    except OSError:  # ELOOP: a symbolic link; anything else: not a lock we can use
        raise refused from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
        os.close(fd)
        raise refused
    return fd


def _lock(fd: int) -> None:
    if sys.platform == "win32":  # pragma: no cover - POSIX CI
        import msvcrt

        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
    else:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


# --- converting runs written by older flockzoo versions ----------------------------------


def upgrade_legacy_run(run: Path) -> list[Path]:
    """Rewrite a run folder's pickled checkpoints and replay chunks in this format.

    This UNPICKLES the old files (`torch.load(weights_only=False)`), which runs any code
    they hold: call it only on runs you trust. Returns the files rewritten."""
    run = Path(run)
    load_run_config(run)
    written = []
    for folder, kind in (("checkpoints", "checkpoint"), ("buffer", "replay-chunk")):
        for path in sorted((run / folder).glob("epoch_*.pt")):
            try:
                raw = read_bytes(path, MAX_RECORD_BYTES[kind])
            except FileRefused as error:
                raise CheckpointError(str(error)) from None
            if raw[:1] == b"{":
                continue  # already in this format
            match = _EPOCH_FILE.search(path.name)
            if match is None:
                raise CheckpointError(f"{path}: not an epoch file name (epoch_NNNN.pt)")
            epoch = int(match.group(1))
            old = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=False)  # trusted
            if kind == "checkpoint":
                state = old["state"]
                if not isinstance(state["noise"], list):  # one-size runs of early versions
                    state["noise"] = [state["noise"]]
                if "env" in state["rng"]:
                    state["rng"]["envs"] = [state["rng"].pop("env")]
                for row in state.get("rows", []):
                    if "success_rate" in row:
                        row["train_success"] = row.pop("success_rate")
                save_checkpoint(run, old["epoch"], TrainConfig.from_json(old["config"]), state)
            else:
                save_chunk(path, epoch, old)
            written.append(path)
    return written
