"""Where a trained actor comes from, resolved without building it: the checkpoint file a run
folder or `RUN:WHICH` names, a run's best checkpoint, and the run config of a checkpoint or of a
shipped policy's card. Base install only (torch, no TensorDict), and below every module that
loads, trains or evaluates an actor, so each of them resolves a source the same way:
[`flockzoo.training.sources`][flockzoo.training.sources] (policies for evaluation),
[`flockzoo.training.policy`][flockzoo.training.policy] (TorchRL actors) and
[`flockzoo.training.selection`][flockzoo.training.selection] (the best epoch) all import it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from flockzoo import pretrained
from flockzoo.training.checkpoint import (
    CheckpointError,
    epoch_file,
    latest_epoch,
    load_checkpoint,
)
from flockzoo.training.config import TrainConfig

BEST_NAME = "best.pt"
"""The best checkpoint's file name in `RUN/checkpoints`."""


def best_file(run: Path) -> Path:
    """The run's best checkpoint (written by the evaluations during training)."""
    return Path(run) / "checkpoints" / BEST_NAME


SELECTORS = ("best", "last")
"""What `RUN:WHICH` may name besides an epoch number."""


def checkpoint_path(path: str | os.PathLike[str]) -> Path:
    """The checkpoint file that `path` names.

    * a checkpoint file: that file;
    * a run folder: its best checkpoint (`checkpoints/best.pt`, written by the deterministic
      evaluations during training) when it has one, else its latest epoch's;
    * `RUN:best`, `RUN:last` (the latest epoch) or `RUN:EPOCH` (e.g. `RUN:3`, epoch 3
      of the run folder RUN).

    A shipped policy (`pretrained:NAME`) has no checkpoint file: load it with
    [`load_actor`][flockzoo.training.policy.load_actor] or
    [`load_source`][flockzoo.training.sources.load_source].
    """
    if pretrained.parse(path) is not None:
        raise CheckpointError(
            f"{path} is a shipped policy (weights and card in flockzoo.pretrained), not a "
            "checkpoint file; load it with load_actor or flockzoo.pretrained.load"
        )
    text = str(path)
    path = Path(path)
    run, colon, which = text.rpartition(":")
    if not path.exists() and colon and run and (which in SELECTORS or _epoch_number(which)):
        folder = Path(run)
        if not folder.is_dir():
            raise CheckpointError(f"checkpoint {text}: run folder {folder} does not exist")
        if which == "best":
            if not os.path.lexists(best_file(folder)):
                raise CheckpointError(
                    f"checkpoint {text}: {folder} has no best checkpoint (it was trained "
                    f"without evaluations, eval_every 0, or before flockzoo kept one); use "
                    f"{folder}:last"
                )
            return best_file(folder)
        epoch = latest_epoch(folder) if which == "last" else int(which)
        if epoch is None:
            raise CheckpointError(f"checkpoint {text}: {folder} holds no checkpoint")
        file = epoch_file(folder / "checkpoints", epoch)
        if not file.is_file():
            raise CheckpointError(f"checkpoint {text}: {file} does not exist")
        return file
    if not path.exists():
        raise CheckpointError(
            f"checkpoint {path} does not exist (a run folder, a .pt file, RUN:best, "
            "RUN:last, RUN:EPOCH, or pretrained:NAME)"
        )
    if path.is_dir():
        if os.path.lexists(best_file(path)):  # a damaged best.pt is refused, not skipped
            return best_file(path)
        last = latest_epoch(path)
        if last is None:
            raise CheckpointError(f"{path} holds no checkpoint")
        return epoch_file(path / "checkpoints", last)
    return path


def _epoch_number(text: str) -> bool:
    """Whether `text` names an epoch (ASCII digits: `str.isdigit` also takes "²")."""
    return text.isascii() and text.isdigit()


def card_config(card: dict[str, Any]) -> TrainConfig:
    """The run config a card records (`training.config`, a TrainConfig as a JSON object)."""
    try:
        return TrainConfig.from_json(json.dumps(card["training"]["config"]))
    except (KeyError, TypeError, ValueError) as error:
        raise pretrained.PretrainedError(
            f"the card of pretrained policy {card.get('name')!r} holds no valid run config "
            f"(training.config): {error}"
        ) from error


def source_config(source: str | os.PathLike[str]) -> TrainConfig:
    """The run config the source's actor was trained with (population, scenario, options)."""
    name = pretrained.parse(source)
    if name is not None:
        return card_config(pretrained.card(name))
    return TrainConfig.from_json(load_checkpoint(checkpoint_path(source))["config"])
