"""The policy of a trained actor every command is given (`--checkpoint`, `--init-actor`).

A source is one of

* `pretrained:NAME`: a policy shipped in [`flockzoo.pretrained`][flockzoo.pretrained] (torch alone);
* a run folder (its best checkpoint, else its latest epoch), a checkpoint file, or
  `RUN:best` / `RUN:last` / `RUN:EPOCH`
  ([`checkpoint_path`][flockzoo.training.resolve.checkpoint_path]; needs the `train` extra to
  rebuild the TorchRL actor).

`flockzoo evaluate` / `render` take the source's config
([`source_config`][flockzoo.training.resolve.source_config], which reads no weights) and policy
([`source_policy`][flockzoo.training.sources.source_policy]); sweeps and tuning take its policy
and its policy-interface options, both from one read
([`load_source`][flockzoo.training.sources.load_source]);
`flockzoo train --init-actor` takes the TorchRL actor of
[`flockzoo.training.policy.load_actor`][flockzoo.training.policy.load_actor]. The resolution
itself lives below all of them, in [`flockzoo.training.resolve`][flockzoo.training.resolve].
"""

from __future__ import annotations

import os
from collections.abc import Callable

from flockzoo import pretrained
from flockzoo.policy import Policy
from flockzoo.training.config import TrainConfig
from flockzoo.training.resolve import card_config, source_config

__all__ = ["load_source", "source_config", "source_policy"]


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
        return card_config(policy.card), policy
    from flockzoo.training.policy import as_policy, load_actor

    config, actor = load_actor(source, report=report)
    return config, as_policy(actor)
