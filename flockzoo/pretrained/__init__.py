"""Pretrained policies shipped inside the package: weights as data, a card per policy.

>>> import flockzoo, flockzoo.pretrained as pretrained
>>> pretrained.names()                                  # doctest: +SKIP
['flock_n9']
>>> policy = pretrained.load("flock_n9")                # doctest: +SKIP
>>> env = policy.parallel_env()                         # the env it was trained in
>>> actions = policy(observations, None)                # (..., n, obs_dim) -> (..., n, 2)
>>> paper = pretrained.load("paper_n100")               # doctest: +SKIP
>>> actions = paper(observations, state)                # reads state (..., 10, 10, 3)

Every policy NAME is two files in this folder:

* `NAME.npz`: the actor's `state_dict` as little-endian float32 arrays in a NumPy archive, read
  with `numpy.load(allow_pickle=False)`: nothing in it is unpickled or run. Its SHA-256 is in the
  card and checked before the file is parsed.
* `NAME.json`: the card ([`CARD_FORMAT`][flockzoo.pretrained.CARD_FORMAT]): what the actor is
  (`actor.type`, its sizes, the env options it was trained with, action frame included), how it
  was trained (the `flockzoo train` command, the full run config, the checkpoint it was exported
  from) and what it scored (`metrics`: each row names the exact `flockzoo evaluate` command that
  measured it).

Three actor types ([`ACTOR_TYPES`][flockzoo.pretrained.ACTOR_TYPES]):

* `"shared"`: the decentralized MLP
  [`flockzoo.nets.actor.SharedActorNet`][flockzoo.models.SharedActorNet] (keys `mlp.0.weight`
  ...; card: `hidden`, `obs_dim`, `action_dim`). Each robot acts on its own observation; any n.
* `"paper"`: the paper's centralized CNN
  [`flockzoo.nets.paper.PaperActor`][flockzoo.models.PaperActor] (keys `trunk.layers.0.weight`,
  `head.0.weight` ...; card: `n_agents`, `in_channels`, `grid_side`). It reads the state grid
  and acts for its fixed population n = `grid_side`^2 only.
* `"residual"`: the tuned boids plus a learned, bounded correction,
  [`flockzoo.nets.residual.ResidualBoidsNet`][flockzoo.nets.residual.ResidualBoidsNet] (keys
  `mlp.0.weight` ...; card: `hidden`, `obs_dim`, `action_dim`, `scale`, the boids parameters
  `base` and the sensor facts `sensing`). Decentralized like `"shared"`; any n.

Loading needs torch alone (not TorchRL): each network is the very module its TorchRL actor
wraps, from modules that import no TorchRL (tests prove a loaded policy gives the trained actor's
actions). `pretrained:NAME` is accepted wherever a checkpoint is (`flockzoo evaluate/render
--checkpoint`, `sweep`/`tune --checkpoint LABEL=pretrained:NAME`, `flockzoo train
--init-actor`); [`flockzoo.training.sources`][flockzoo.training.sources] resolves it.
`benchmarks/export_pretrained.py RUN_DIR NAME` adds a policy from a run folder.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import os
import zipfile
from importlib.resources import files
from pathlib import Path
from typing import Any, overload

import numpy as np
import torch

from flockzoo._files import FileRefused, inside, read_bytes, read_text
from flockzoo.nets.actor import SharedActorNet
from flockzoo.nets.paper import PaperActor
from flockzoo.nets.residual import ResidualBoidsNet
from flockzoo.scenarios import fixed_map_options, held_out_map_options

PREFIX = "pretrained:"
"""How a checkpoint argument names a shipped policy: `pretrained:NAME`."""
CARD_FORMAT = "flockzoo-pretrained/1"
"""Format tag of every card; a card with another tag is refused."""
CARD_FIELDS = ("name", "format", "summary", "weights", "actor", "env", "training", "metrics")
"""Keys every card has."""
ACTOR_TYPES = ("shared", "paper", "residual")
"""Actor types a pretrained policy can be: the decentralized MLP (`"shared"`, any n), the
paper's centralized CNN over the state grid (`"paper"`, its training population only) and the
tuned boids plus a learned correction (`"residual"`, decentralized, any n)."""

MAX_CARD_BYTES = 2**20
"""Largest card read [bytes] (1 MiB; a card is a few kB)."""
MAX_WEIGHTS_BYTES = 256 * 2**20
"""Largest weights file read, and the most its arrays may declare unpacked [bytes] (256 MiB;
the shipped ones are under 1 MB)."""

ActorNet = SharedActorNet | PaperActor | ResidualBoidsNet
"""The network of a pretrained policy, by its card's actor type."""

__all__ = [
    "ACTOR_TYPES",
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
    # exists, not is_file: a weights file that is a FIFO or a device is refused by name later
    return sorted(p.stem for p in folder.glob("*.json") if p.with_suffix(".npz").exists())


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
        data = json.loads(read_text(path, MAX_CARD_BYTES, limit_name="MAX_CARD_BYTES"))
    except FileRefused as error:
        raise PretrainedError(f"pretrained card {error}") from None
    except (OSError, ValueError, RecursionError) as error:  # bad JSON, 5000-digit numbers
        raise PretrainedError(
            f"pretrained card {path} is unreadable: {type(error).__name__}: {error}"
        ) from None
    if not isinstance(data, dict) or data.get("format") != CARD_FORMAT:
        raise PretrainedError(f"pretrained card {path} is not a {CARD_FORMAT} card")
    missing = [k for k in CARD_FIELDS if k not in data]
    if missing:
        raise PretrainedError(f"pretrained card {path} lacks {missing}")
    if data["name"] != name:
        raise PretrainedError(f"pretrained card {path} is for {data['name']!r}, not {name!r}")
    weights = data["weights"]
    if not (
        isinstance(weights, dict)
        and isinstance(weights.get("file"), str)
        and isinstance(weights.get("sha256"), str)
    ):
        raise PretrainedError(f"pretrained card {path}: weights must name a file and its sha256")
    if not isinstance(data["actor"], dict):
        raise PretrainedError(f"pretrained card {path}: actor must be an object")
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
        raw = read_bytes(path, MAX_WEIGHTS_BYTES, limit_name="MAX_WEIGHTS_BYTES")
    except FileRefused as error:
        raise PretrainedError(f"pretrained weights {error}") from None
    except OSError as error:
        raise PretrainedError(f"pretrained weights {path} are unreadable: {error}") from error
    digest = hashlib.sha256(raw).hexdigest()
    if digest != sha256:
        raise PretrainedError(
            f"pretrained weights {path} are corrupt or were replaced: SHA-256 {digest} does not "
            f"match {sha256} in the card"
        )
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as members:  # a zip bomb declares its sizes
            unpacked = sum(info.file_size for info in members.infolist())
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError) as error:
        raise PretrainedError(
            f"pretrained weights {path} are not a NumPy archive: {error}"
        ) from None
    if unpacked > MAX_WEIGHTS_BYTES:
        raise PretrainedError(
            f"pretrained weights {path} declare {unpacked} bytes unpacked, more than the "
            f"{MAX_WEIGHTS_BYTES} (MAX_WEIGHTS_BYTES) accepted; refused unread"
        )
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as error:
        raise PretrainedError(
            f"pretrained weights {path} are not a NumPy archive: {error}"
        ) from error
    for key, array in arrays.items():
        if array.dtype != np.dtype("<f4"):
            raise PretrainedError(
                f"pretrained weights {path}: {key} is {array.dtype}, expected little-endian float32"
            )
        if not np.isfinite(array).all():
            raise PretrainedError(f"pretrained weights {path}: {key} holds NaN or inf weights")
    return arrays


def state_dict(name: str, directory: str | Path | None = None) -> dict[str, torch.Tensor]:
    """The actor's weights (the `state_dict()` keys of its network), checked against the card."""
    info = card(name, directory)["weights"]
    folder = _folder(directory)
    try:
        path = inside(folder, info["file"], f"pretrained card {folder / name}.json")
    except FileRefused as error:
        raise PretrainedError(str(error)) from None
    return {k: torch.from_numpy(v.copy()) for k, v in read_weights(path, info["sha256"]).items()}


def build_net(info: dict[str, Any]) -> ActorNet:
    """The untrained network that card `info` describes (`info["actor"]["type"]`).

    Raises:
        PretrainedError: the card lacks a size of its actor type, or the sizes do not make a
            network (e.g. a paper actor whose `n_agents` is not `grid_side`^2).
    """
    actor = info["actor"]
    try:
        if actor["type"] == "paper":
            net: ActorNet = PaperActor(int(actor["n_agents"]), int(actor["in_channels"]))
            if net.k != int(actor["grid_side"]):
                raise ValueError(
                    f"grid_side {actor['grid_side']} is not sqrt(n_agents={net.n_agents})"
                )
            return net
        if actor["type"] == "residual":
            return ResidualBoidsNet.from_description(actor)
        return SharedActorNet(int(actor["obs_dim"]), actor["hidden"], int(actor["action_dim"]))
    except (KeyError, TypeError, ValueError) as error:
        raise PretrainedError(
            f"the card of pretrained policy {info['name']!r} does not describe a "
            f"{actor['type']} actor ({actor}): {error!r}"
        ) from error


def _check_sizes(info: dict[str, Any], stored: int) -> None:
    """Refuse a card whose sizes describe a network far larger than the `stored` numbers of
    its weights file, before it is built (a hidden width of 1e6 would allocate terabytes)."""
    actor = info["actor"]
    dims = [actor.get("obs_dim"), *(actor.get("hidden") or []), actor.get("action_dim")]
    if actor["type"] == "paper":
        dims = [actor.get("n_agents"), actor.get("in_channels"), actor.get("grid_side")]
    if not all(isinstance(d, int) and not isinstance(d, bool) and 0 < d <= 2**20 for d in dims):
        raise PretrainedError(
            f"the card of pretrained policy {info['name']!r}: actor sizes {dims} are not whole "
            f"numbers in [1, {2**20}]"
        )
    if actor["type"] != "paper":
        needed = sum(a * b + b for a, b in itertools.pairwise(dims))
        if needed > 2 * stored:
            raise PretrainedError(
                f"the card of pretrained policy {info['name']!r} describes an actor of "
                f"{needed} parameters ({dims}), its weights file holds {stored} numbers"
            )


def load_net(name: str, directory: str | Path | None = None) -> ActorNet:
    """The policy's network in eval mode (CPU, float32, no gradients):
    [`SharedActorNet`][flockzoo.models.SharedActorNet] or
    [`PaperActor`][flockzoo.models.PaperActor], by the card's actor type."""
    info = card(name, directory)
    actor = info["actor"]
    weights = state_dict(name, directory)
    _check_sizes(info, sum(w.numel() for w in weights.values()))
    net = build_net(info)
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

    `obs` is (..., n, obs_dim) and `state` the state grid (..., k, k, C), torch tensors
    (actions come back as a tensor on the input's device) or NumPy arrays (actions come back as
    float32 NumPy); actions are (..., n, 2), in the run's action frame (the card's
    `actor.action_frame`, also in `env_kwargs`).

    * A `"shared"` policy is decentralized: each robot acts on its own observation, `state` is
      ignored (None is fine), any n works.
    * A `"paper"` policy is the centralized CNN: it reads `state` alone (`obs` may be None) and
      acts for its training population [`n_agents`][flockzoo.pretrained.PretrainedPolicy.n_agents]
      only; another n (from `obs` or the grid) is a `ValueError` naming the policy and its n.

    `env_kwargs` are the arguments of the versioned module's `parallel_env` (its `version`
    names the module: `flockzoo.flock_v0` for the policies shipped so far, trained before
    [`flockzoo.flock_v1`][flockzoo.flock_v1] existed) /
    [`flockzoo.evaluation.evaluate`][flockzoo.evaluation.evaluate] for the env it was trained in
    (a policy trained on fresh maps per episode gets `map_seeds="held_out"`, and none on a
    scenario without seeds); change `scenario` freely (and `n_agents` for a shared policy),
    keep the options: some change what the policy reads (`path_lookahead`).
    """

    def __init__(self, name: str, card: dict[str, Any], net: ActorNet) -> None:
        self.name, self.card, self.net = name, card, net

    @property
    def n_agents(self) -> int | None:
        """The one population a `"paper"` policy acts for; None for a shared one (any n)."""
        return self.net.n_agents if isinstance(self.net, PaperActor) else None

    @property
    def env_kwargs(self) -> dict[str, Any]:
        env = self.card["env"]
        # a card that names no task version predates flock_v1: it was trained on flock_v0
        trained = {"version": 0, **env["env_options"]}
        options = fixed_map_options(env["scenario"], held_out_map_options(trained))
        return {"n_agents": env["agents"], "scenario": env["scenario"], **options}

    def parallel_env(self, **overrides: Any) -> Any:
        """The PettingZoo env it was trained in: `parallel_env(**env_kwargs)` of the versioned
        module its `version` names, `overrides` (e.g. `n_agents`, `scenario`, `max_cycles`)
        applied."""
        import importlib

        kwargs = {**self.env_kwargs, **overrides}
        module = importlib.import_module(f"flockzoo.flock_v{kwargs['version']}")
        return module.parallel_env(**kwargs)

    def to(self, device: str | torch.device) -> PretrainedPolicy:
        self.net.to(device)
        return self

    @overload
    def __call__(self, obs: torch.Tensor, state: object = None) -> torch.Tensor: ...
    @overload
    def __call__(self, obs: np.ndarray, state: object = None) -> np.ndarray: ...
    @overload
    def __call__(self, obs: None, state: torch.Tensor) -> torch.Tensor: ...
    @overload
    def __call__(self, obs: None, state: np.ndarray) -> np.ndarray: ...
    @torch.no_grad()
    def __call__(
        self, obs: torch.Tensor | np.ndarray | None, state: object = None
    ) -> torch.Tensor | np.ndarray:
        if isinstance(self.net, PaperActor):
            return self._paper(self.net, obs, state)
        if obs is None:
            raise ValueError(f"pretrained policy {self.name!r} (shared actor) needs obs, got None")
        if isinstance(obs, torch.Tensor):
            return self.net(obs.to(torch.float32))
        out = self.net(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
        return out.numpy()

    def _paper(
        self, net: PaperActor, obs: torch.Tensor | np.ndarray | None, state: object
    ) -> torch.Tensor | np.ndarray:
        """The centralized actor: `state` (..., k, k, C) -> (..., n, 2), n checked."""
        n, k, c = net.n_agents, net.k, net.in_channels
        what = f"pretrained policy {self.name!r} is the paper's centralized actor for n={n}"
        if obs is not None and (np.ndim(obs) < 2 or obs.shape[-2] != n):
            got = obs.shape[-2] if np.ndim(obs) >= 2 else "?"
            raise ValueError(
                f"{what} only: obs of shape {tuple(obs.shape)} has n={got} robots (a centralized "
                f"actor cannot change its population; a shared policy can)"
            )
        if not isinstance(state, torch.Tensor | np.ndarray):
            raise ValueError(
                f"{what}: it reads the state grid, so state must be a ({k}, {k}, {c}) grid "
                f"(batched: (..., {k}, {k}, {c})), got {type(state).__name__}"
            )
        if state.ndim < 3 or tuple(state.shape[-3:]) != (k, k, c):
            raise ValueError(
                f"{what}: state must be (..., {k}, {k}, {c}), got {tuple(state.shape)} (a grid "
                "of another population or channel count)"
            )
        if isinstance(state, torch.Tensor):
            return net(state.to(torch.float32))
        return net(torch.as_tensor(np.asarray(state, dtype=np.float32))).numpy()

    def __repr__(self) -> str:
        a = self.card["actor"]
        if a["type"] == "paper":
            grid = f"{a['grid_side']}x{a['grid_side']}x{a['in_channels']}"
            return f"PretrainedPolicy({self.name!r}, paper n={a['n_agents']}, state {grid})"
        if a["type"] == "residual":
            return (
                f"PretrainedPolicy({self.name!r}, residual on boids {a['hidden']}, "
                f"scale={a['scale']}, obs_dim={a['obs_dim']})"
            )
        return f"PretrainedPolicy({self.name!r}, {a['type']} {a['hidden']}, obs_dim={a['obs_dim']})"


def load(name: str, directory: str | Path | None = None) -> PretrainedPolicy:
    """The shipped policy `name` as a callable (torch alone; TorchRL is not needed)."""
    return PretrainedPolicy(name, card(name, directory), load_net(name, directory))
