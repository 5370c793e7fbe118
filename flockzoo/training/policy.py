"""Load a trained actor from a run folder or checkpoint, as a batched-tensor policy."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training.policy (trained checkpoints)", error) from error

from flockzoo.envs.torchrl import GROUP
from flockzoo.policy import Policy
from flockzoo.task import ObservationLayout
from flockzoo.training import builders
from flockzoo.training.checkpoint import (
    CheckpointError,
    epoch_file,
    latest_epoch,
    load_checkpoint,
    load_run_config,
)
from flockzoo.training.config import TrainConfig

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
    [`flockzoo.training.sources`][flockzoo.training.sources].
    """
    from flockzoo import pretrained

    if pretrained.parse(path) is not None:
        raise CheckpointError(
            f"{path} is a shipped policy (weights and card in flockzoo.pretrained), not a "
            "checkpoint file; load it with load_actor or flockzoo.pretrained.load"
        )
    from flockzoo.training.selection import best_file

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


def load_actor(
    path: str | os.PathLike[str],
    device: str = "cpu",
    report: Callable[[str], object] | None = None,
) -> tuple[TrainConfig, TensorDictModule]:
    """The trained actor of a run folder (its best checkpoint, else its latest epoch) or of
    the checkpoint file `path` names
    ([`checkpoint_path`][flockzoo.training.policy.checkpoint_path]), in eval mode.

    `pretrained:NAME` gives a policy shipped in [`flockzoo.pretrained`][flockzoo.pretrained] (its
    card's run config, its weights).

    The file is read as data (checksum, then a weights-only load): a corrupt, foreign or
    pickled file raises [`CheckpointError`][flockzoo.training.CheckpointError] naming it, and
    nothing in it is run. `report`, when given, is called with one line saying what was
    loaded (`loaded RUN/checkpoints/best.pt: epoch 3, critic local`)."""
    from flockzoo import pretrained
    from flockzoo.training.sources import pretrained_actor

    name = pretrained.parse(path)
    if name is not None:
        return pretrained_actor(name, device)
    file = checkpoint_path(path)
    payload = load_checkpoint(file)
    config = TrainConfig.from_json(payload["config"])
    if (file.parent.parent / "config.json").is_file():
        load_run_config(file.parent.parent)  # a broken run folder should fail loudly too
    layout = ObservationLayout.from_config(config.flock_config())
    actor = builders.make_actor(config, layout.size)
    try:
        actor.load_state_dict(payload["state"]["actor"])
    except (KeyError, RuntimeError) as error:
        raise CheckpointError(
            f"checkpoint {file} does not hold a matching actor: {error}"
        ) from error
    if report is not None:
        report(f"loaded {file}: epoch {payload['epoch']}, critic {config.critic}")
    return config, actor.to(device).eval()


def as_policy(actor: TensorDictModule) -> Policy:
    """Wrap a TensorDict actor as `policy(obs, state) -> action` on batched tensors."""

    @torch.no_grad()
    def policy(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        td = TensorDict(
            {GROUP: TensorDict({"observation": obs}, batch_size=obs.shape[:2]), "state": state},
            batch_size=obs.shape[:1],
        )
        return actor(td).get((GROUP, "action"))

    return policy
