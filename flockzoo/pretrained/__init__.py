"""Pretrained policies shipped inside the package: weights as data, a card per policy.

>>> import flockzoo, flockzoo.pretrained as pretrained
>>> pretrained.names()                                  # doctest: +SKIP
['flock_n9']
>>> policy = pretrained.load("flock_n9")                # doctest: +SKIP
>>> env = flockzoo.parallel_env(**policy.env_kwargs)    # the env it was trained in
>>> actions = policy(observations, None)                # (..., n, obs_dim) -> (..., n, 2)

Every policy NAME is two files in this folder:

* `NAME.npz`: the shared actor's `state_dict` (the keys of
  [`SharedActorNet`][flockzoo.models.SharedActorNet], `mlp.0.weight` ...) as little-endian float32
  arrays in a NumPy archive, read with `numpy.load(allow_pickle=False)`: nothing in it is
  unpickled or run. Its SHA-256 is in the card and checked before the file is parsed.
* `NAME.json`: the card ([`CARD_FORMAT`][flockzoo.pretrained.CARD_FORMAT]): what the actor is (type,
  hidden widths, observation and action sizes, the env options it was trained with, action frame
  included), how it was trained (the `flockzoo train` command, the full run config, the checkpoint
  it was exported from) and what it scored (`metrics`: each row names the exact
  `flockzoo evaluate` command that measured it).

Loading needs torch alone (not TorchRL): the network is
[`flockzoo.actor_net.SharedActorNet`][flockzoo.models.SharedActorNet], the very module the TorchRL
actor wraps, and it imports no TorchRL (a test proves the loaded policy gives the trained actor's
actions). `pretrained:NAME` is accepted wherever a checkpoint is (`flockzoo evaluate/render
--checkpoint`, `sweep`/`tune --checkpoint LABEL=pretrained:NAME`, `flockzoo train
--init-actor`); [`flockzoo.training.sources`][flockzoo.training.sources] resolves it.
`benchmarks/export_pretrained.py RUN_DIR NAME` adds a policy from a run folder.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from importlib.resources import files
from pathlib import Path
from typing import Any, overload

import numpy as np
import torch

from flockzoo.actor_net import SharedActorNet

PREFIX = "pretrained:"
"""How a checkpoint argument names a shipped policy: `pretrained:NAME`."""
CARD_FORMAT = "flockzoo-pretrained/1"
"""Format tag of every card; a card with another tag is refused."""
CARD_FIELDS = ("name", "format", "summary", "weights", "actor", "env", "training", "metrics")
"""Keys every card has."""
ACTOR_TYPES = ("shared",)
"""Actor types a pretrained policy can be (the decentralized MLP: it runs at any n)."""

__all__ = [
    "CARD_FORMAT",
    "PREFIX",
    "PretrainedError",
    "PretrainedPolicy",
    "card",
    "load",
    "load_net",
    "names",
    "parse",
    "state_dict",
]


class PretrainedError(ValueError):
    """An unknown policy name, or a card or weights file that is damaged or does not fit."""


def _folder(directory: str | Path | None) -> Path:
    return Path(directory) if directory is not None else Path(str(files(__name__)))


def names(directory: str | Path | None = None) -> list[str]:
    """The shipped policies (those with a card and a weights file), sorted."""
    folder = _folder(directory)
    return sorted(p.stem for p in folder.glob("*.json") if p.with_suffix(".npz").is_file())


def _card_file(name: str, directory: str | Path | None) -> Path:
    known = names(directory)
    if name not in known:
        raise PretrainedError(
            f"unknown pretrained policy {name!r}; shipped: {known} (flockzoo.pretrained.names())"
        )
    return _folder(directory) / f"{name}.json"


def card(name: str, directory: str | Path | None = None) -> dict[str, Any]:
    """The card of policy `name` (a fresh dict: training, architecture, metrics)."""
    path = _card_file(name, directory)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise PretrainedError(f"pretrained card {path} is unreadable: {error}") from error
    if not isinstance(data, dict) or data.get("format") != CARD_FORMAT:
        raise PretrainedError(f"pretrained card {path} is not a {CARD_FORMAT} card")
    missing = [k for k in CARD_FIELDS if k not in data]
    if missing:
        raise PretrainedError(f"pretrained card {path} lacks {missing}")
    if data["name"] != name:
        raise PretrainedError(f"pretrained card {path} is for {data['name']!r}, not {name!r}")
    if data["actor"].get("type") not in ACTOR_TYPES:
        raise PretrainedError(
            f"pretrained card {path}: actor type {data['actor'].get('type')!r} is not one of "
            f"{ACTOR_TYPES}"
        )
    return data


def parse(source: str | os.PathLike[str] | None) -> str | None:
    """The policy name when `source` is `pretrained:NAME` (checked: an unknown name is a
    [`PretrainedError`][flockzoo.pretrained.PretrainedError] listing
    [`names`][flockzoo.pretrained.names]); None for any other checkpoint source."""
    if source is None:
        return None
    text = str(source)
    if not text.startswith(PREFIX):
        return None
    name = text[len(PREFIX) :]
    _card_file(name, None)
    return name


def read_weights(path: str | Path, sha256: str) -> dict[str, np.ndarray]:
    """The float32 arrays of an `.npz` weights file whose SHA-256 must be `sha256`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise PretrainedError(f"pretrained weights {path} are unreadable: {error}") from error
    digest = hashlib.sha256(raw).hexdigest()
    if digest != sha256:
        raise PretrainedError(
            f"pretrained weights {path} are corrupt or were replaced: SHA-256 {digest} does not "
            f"match {sha256} in the card"
        )
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (ValueError, OSError, EOFError) as error:
        raise PretrainedError(
            f"pretrained weights {path} are not a NumPy archive: {error}"
        ) from error
    for key, array in arrays.items():
        if array.dtype != np.dtype("<f4"):
            raise PretrainedError(
                f"pretrained weights {path}: {key} is {array.dtype}, expected little-endian float32"
            )
    return arrays


def state_dict(name: str, directory: str | Path | None = None) -> dict[str, torch.Tensor]:
    """The actor's weights (`SharedActorNet.state_dict()` keys), checked against the card."""
    info = card(name, directory)["weights"]
    path = _folder(directory) / info["file"]
    return {k: torch.from_numpy(v.copy()) for k, v in read_weights(path, info["sha256"]).items()}


def load_net(name: str, directory: str | Path | None = None) -> SharedActorNet:
    """The policy's network in eval mode (CPU, float32, no gradients)."""
    info = card(name, directory)
    actor = info["actor"]
    net = SharedActorNet(int(actor["obs_dim"]), actor["hidden"], int(actor["action_dim"]))
    weights = state_dict(name, directory)
    try:
        net.load_state_dict(weights)
    except RuntimeError as error:
        raise PretrainedError(
            f"pretrained weights {info['weights']['file']} do not fit the actor in the card of "
            f"{name!r} ({actor}): {error}"
        ) from error
    for p in net.parameters():
        p.requires_grad_(False)
    return net.eval()


class PretrainedPolicy:
    """`policy(obs, state=None) -> actions`, the evaluation convention of flockzoo.

    `obs` is (..., n, obs_dim), a torch tensor (actions come back as a tensor on its
    device) or a NumPy array (actions come back as float32 NumPy); `state` is ignored (the
    actor is decentralized: each robot acts on its own observation). `env_kwargs` are the
    arguments of [`flockzoo.parallel_env`][flockzoo.parallel_env] /
    [`flockzoo.evaluation.evaluate`][flockzoo.evaluation.evaluate] for the env it was trained in;
    change `n_agents` and `scenario` freely, keep the options.
    """

    def __init__(self, name: str, card: dict[str, Any], net: SharedActorNet) -> None:
        self.name, self.card, self.net = name, card, net

    @property
    def env_kwargs(self) -> dict[str, Any]:
        env = self.card["env"]
        return {"n_agents": env["agents"], "scenario": env["scenario"], **env["env_options"]}

    def to(self, device: str | torch.device) -> PretrainedPolicy:
        self.net.to(device)
        return self

    @overload
    def __call__(self, obs: torch.Tensor, state: object = None) -> torch.Tensor: ...
    @overload
    def __call__(self, obs: np.ndarray, state: object = None) -> np.ndarray: ...
    @torch.no_grad()
    def __call__(
        self, obs: torch.Tensor | np.ndarray, state: object = None
    ) -> torch.Tensor | np.ndarray:
        if isinstance(obs, torch.Tensor):
            return self.net(obs.to(torch.float32))
        out = self.net(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
        return out.numpy()

    def __repr__(self) -> str:
        a = self.card["actor"]
        return f"PretrainedPolicy({self.name!r}, {a['type']} {a['hidden']}, obs_dim={a['obs_dim']})"


def load(name: str, directory: str | Path | None = None) -> PretrainedPolicy:
    """The shipped policy `name` as a callable (torch alone; TorchRL is not needed)."""
    return PretrainedPolicy(name, card(name, directory), load_net(name, directory))
