"""Where every command resolves a trained actor it is given (`--checkpoint`, `--init-actor`).

A source is one of

* `pretrained:NAME`: a policy shipped in [`flockzoo.pretrained`][flockzoo.pretrained] (torch alone);
* a run folder (its best checkpoint, else its latest epoch), a checkpoint file, or
  `RUN:best` / `RUN:last` / `RUN:EPOCH`
  ([`flockzoo.training.policy.checkpoint_path`][flockzoo.training.policy.checkpoint_path]; needs the
  `train` extra to rebuild the TorchRL actor).

`flockzoo evaluate` / `render` take the source's config
([`source_config`][flockzoo.training.sources.source_config]) and policy
([`source_policy`][flockzoo.training.sources.source_policy]); sweeps and tuning take its policy
and its policy-interface options, both from one read
([`load_source`][flockzoo.training.sources.load_source]);
`flockzoo train --init-actor` takes the TorchRL actor of
[`flockzoo.training.policy.load_actor`][flockzoo.training.policy.load_actor], which goes through
[`pretrained_actor`][flockzoo.training.sources.pretrained_actor] for a pretrained source.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import torch

from flockzoo import pretrained
from flockzoo.paper_net import PaperActor
from flockzoo.policy import Policy
from flockzoo.residual_net import ResidualBoidsNet
from flockzoo.training.config import TrainConfig

if TYPE_CHECKING:  # the train extra; this module runs on the base install
    from tensordict.nn import TensorDictModule


def _card_config(card: dict[str, Any]) -> TrainConfig:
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
        return _card_config(pretrained.card(name))
    from flockzoo.training.checkpoint import load_checkpoint
    from flockzoo.training.policy import checkpoint_path

    return TrainConfig.from_json(load_checkpoint(checkpoint_path(source))["config"])


def source_policy(source: str | os.PathLike[str]) -> Policy:
    """`policy(obs, state) -> actions` of the source's actor, deterministic."""
    return load_source(source)[1]


def load_source(
    source: str | os.PathLike[str], report: Callable[[str], object] | None = None
) -> tuple[TrainConfig, Policy]:
    """(run config, policy) of the source: what
    [`source_config`][flockzoo.training.sources.source_config] and
    [`source_policy`][flockzoo.training.sources.source_policy] give, with the checkpoint file
    read (checksum, weights-only load) once instead of once for each, and the same errors.
    `report` is called with what was loaded (a checkpoint: its file, epoch and critic)."""
    name = pretrained.parse(source)
    if name is not None:
        policy = pretrained.load(name)
        return _card_config(policy.card), policy
    from flockzoo.training.policy import as_policy, load_actor

    config, actor = load_actor(source, report=report)
    return config, as_policy(actor)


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
    from flockzoo.training import builders

    info = pretrained.card(name, directory)
    config = _card_config(info)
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
