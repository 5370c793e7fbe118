"""Load a trained actor from a run folder or checkpoint, as a batched-tensor policy."""

from __future__ import annotations

from pathlib import Path

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training.policy (trained checkpoints)", error) from error

from flockzoo.envs.torchrl import GROUP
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


def checkpoint_path(path: str | Path) -> Path:
    """A checkpoint file itself, or a run folder's latest checkpoint."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist (a run folder or a .pt file)")
    if path.is_dir():
        last = latest_epoch(path)
        if last is None:
            raise CheckpointError(f"{path} holds no checkpoint")
        return epoch_file(path / "checkpoints", last)
    return path


def load_actor(path: str | Path, device: str = "cpu") -> tuple[TrainConfig, TensorDictModule]:
    """The trained actor of a run folder or checkpoint file, in eval mode.

    The file is read as data (checksum, then a weights-only load): a corrupt, foreign or
    pickled file raises :class:`CheckpointError` naming it, and nothing in it is run."""
    file = checkpoint_path(path)
    payload = load_checkpoint(file)
    config = TrainConfig.from_json(payload["config"])
    if (file.parent.parent / "config.json").is_file():
        load_run_config(file.parent.parent)  # a broken run folder should fail loudly too
    layout = ObservationLayout(config.env_options.get("lidar_beams", 36))
    actor = builders.make_actor(config, layout.size)
    try:
        actor.load_state_dict(payload["state"]["actor"])
    except (KeyError, RuntimeError) as error:
        raise CheckpointError(
            f"checkpoint {file} does not hold a matching actor: {error}"
        ) from error
    return config, actor.to(device).eval()


def as_policy(actor: TensorDictModule):
    """Wrap a TensorDict actor as ``policy(obs, state) -> action`` on batched tensors."""

    @torch.no_grad()
    def policy(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        td = TensorDict(
            {GROUP: TensorDict({"observation": obs}, batch_size=obs.shape[:2]), "state": state},
            batch_size=obs.shape[:1],
        )
        return actor(td).get((GROUP, "action"))

    return policy
