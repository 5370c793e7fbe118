"""Run folders and checkpoints: one file per epoch, written atomically, validated on load.

A run folder holds ``config.json``, ``metrics.csv``, ``reward.png`` / ``q_value.png``,
``checkpoints/epoch_XXXX.pt`` (networks, targets, optimizers, exploration noise, every random
generator, the env's generators) and ``buffer/epoch_XXXX.pt`` (the transitions added in that
epoch, so the replay buffer is rebuilt exactly on resume without rewriting it every epoch).

Why so strict: a resumed run must equal the uninterrupted one, and a bad file must never cost a
user their run. Loading checks the file's format tag and the run's config before anything is
touched; writes go to a temporary name first and are renamed into place.
"""

from __future__ import annotations

import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch

from flockzoo.training.config import TrainConfig

FORMAT = "flockzoo-ddpg-checkpoint/1"
_EPOCH_FILE = re.compile(r"epoch_(\d{4,})\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint or run folder that cannot be used; the message says why and where."""


def epoch_file(folder: Path, epoch: int) -> Path:
    return folder / f"epoch_{epoch:04d}.pt"


def atomic_save(obj: Any, path: Path) -> None:
    """torch.save to ``path`` through a temporary file, so a crash leaves no half file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def save_checkpoint(run: Path, epoch: int, config: TrainConfig, state: dict[str, Any]) -> Path:
    """Write ``checkpoints/epoch_XXXX.pt`` with the config it belongs to."""
    payload = {"format": FORMAT, "epoch": epoch, "config": config.to_json(), "state": state}
    path = epoch_file(run / "checkpoints", epoch)
    atomic_save(payload, path)
    return path


def latest_epoch(run: Path) -> int | None:
    """Highest epoch with a checkpoint file, or None."""
    folder = run / "checkpoints"
    epochs = [
        int(m.group(1)) for p in folder.glob("epoch_*.pt") if (m := _EPOCH_FILE.search(p.name))
    ]
    return max(epochs) if epochs else None


def load_checkpoint(path: Path, config: TrainConfig | None = None) -> dict[str, Any]:
    """Load and validate a checkpoint; ``config`` must match the one it was saved with."""
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except (
        pickle.UnpicklingError,
        EOFError,
        RuntimeError,
        zipfile.BadZipFile,
        OSError,
        ValueError,
    ) as error:
        raise CheckpointError(f"checkpoint {path} is corrupt or unreadable: {error}") from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a flockzoo DDPG checkpoint (format {FORMAT})")
    if config is not None:
        saved = TrainConfig.from_json(payload["config"])
        if saved != config:
            diff = sorted(
                k for k in saved.__dataclass_fields__ if getattr(saved, k) != getattr(config, k)
            )
            raise CheckpointError(
                f"checkpoint {path} belongs to a different run configuration "
                f"(differs in {diff}); resume with the run's own config.json"
            )
    return payload


def load_run_config(run: Path) -> TrainConfig:
    """The config a run folder was started with."""
    path = run / "config.json"
    if not path.is_file():
        raise CheckpointError(f"{run} is not a flockzoo run folder (no config.json)")
    try:
        return TrainConfig.load(path)
    except (ValueError, TypeError) as error:
        raise CheckpointError(f"{path} is not a valid run config: {error}") from error
