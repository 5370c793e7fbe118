"""Load a trained actor from a run folder or checkpoint, as a batched-tensor policy."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import cast

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training.policy (trained checkpoints)", error) from error

from flockzoo import pretrained
from flockzoo.envs.torchrl import GROUP
from flockzoo.nets.paper import PaperActor
from flockzoo.nets.residual import ResidualBoidsNet
from flockzoo.policy import Policy
from flockzoo.task import ObservationLayout
from flockzoo.training import builders
from flockzoo.training.checkpoint import CheckpointError, load_checkpoint, load_run_config
from flockzoo.training.config import TrainConfig
from flockzoo.training.resolve import SELECTORS, card_config, checkpoint_path

__all__ = ["SELECTORS", "as_policy", "checkpoint_path", "load_actor", "pretrained_actor"]


def load_actor(
    path: str | os.PathLike[str],
    device: str = "cpu",
    report: Callable[[str], object] | None = None,
) -> tuple[TrainConfig, TensorDictModule]:
    """The trained actor of a run folder (its best checkpoint, else its latest epoch) or of
    the checkpoint file `path` names
    ([`checkpoint_path`][flockzoo.training.resolve.checkpoint_path]), in eval mode.

    `pretrained:NAME` gives a policy shipped in [`flockzoo.pretrained`][flockzoo.pretrained] (its
    card's run config, its weights).

    The file is read as data (checksum, then a weights-only load): a corrupt, foreign or
    pickled file raises [`CheckpointError`][flockzoo.training.CheckpointError] naming it, and
    nothing in it is run. `report`, when given, is called with one line saying what was
    loaded (`loaded RUN/checkpoints/best.pt: epoch 3, critic decentralized`)."""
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


def pretrained_actor(
    name: str, device: str = "cpu", directory: str | Path | None = None
) -> tuple[TrainConfig, TensorDictModule]:
    """(config, TorchRL actor) of the shipped policy `name`, as `load_actor` returns them
    for a checkpoint (so it can seed `flockzoo train --init-actor`).

    The actor is the kind the card names: the shared MLP or the residual actor
    (`("robot", "observation")` -> `("robot", "action")`) or the paper's CNN (`"state"` ->
    `("robot", "action")`, built with the card's population and state channels). `directory`:
    a folder of policies other than the package's (as in
    [`flockzoo.pretrained.load`][flockzoo.pretrained.load]).
    """
    from flockzoo.models import make_paper_actor, residual_actor

    info = pretrained.card(name, directory)
    config = card_config(info)
    built = dataclasses.replace(config, device="cpu")  # the weights are CPU float32
    spec = info["actor"]
    net = pretrained.build_net(info)  # checks the card's sizes
    if isinstance(net, PaperActor):
        actor = make_paper_actor(net.n_agents, net.in_channels)
    elif isinstance(net, ResidualBoidsNet):  # its base and sensor facts come from the card
        actor = residual_actor(net)
    else:
        actor = builders.make_actor(built, int(spec["obs_dim"]))
    # TensorDictModule types .module as any callable; here it is the card's network
    module = cast(torch.nn.Module, actor.module)
    try:
        module.load_state_dict(pretrained.state_dict(name, directory))
    except RuntimeError as error:
        raise pretrained.PretrainedError(
            f"pretrained weights {info['weights']['file']} do not fit the {spec['type']} actor "
            f"in the card of {name!r}: {error}"
        ) from error
    return config, actor.to(device).eval()
