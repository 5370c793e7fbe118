"""Actors: the decentralized shared-parameter MLP (default) and the paper's centralized CNN.

Both write `("robot", "action")` (..., n, 2) in [-1, 1], the body-frame desired velocity
the env expects (docs/training.md).

* [`SharedActorNet`][flockzoo.models.SharedActorNet] /
  [`make_shared_actor`][flockzoo.models.make_shared_actor]: one MLP applied to every robot's local
  observation. It is what a real robot runs (it needs only its own LiDAR and odometry), it works for
  any n, and [`flockzoo.export.export_actor`][flockzoo.export.export_actor] writes it to a file. A
  plain per-robot MLP rather than `torchrl.modules.MultiAgentMLP` because the trained weights must
  be a module that maps ONE robot's observation to its action.
* [`PaperActor`][flockzoo.models.PaperActor] /
  [`make_paper_actor`][flockzoo.models.make_paper_actor]: the paper's LeNet-like CNN over the global
  k x k x 3 state grid, producing all 2n actions at once (section 3). Faithful to the paper but
  centralized, so it needs n = k^2 and cannot run on a single robot. The network lives in the
  torch-only `flockzoo.nets.paper` (a shipped paper policy loads without
  TensorDict) and is re-exported here.
"""

from __future__ import annotations

import torch

from flockzoo._extras import missing_train_extra
from flockzoo.nets.actor import ACTION_DIM, SharedActorNet

try:
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.models", error) from error

from flockzoo.baselines.boids import TUNED_BOIDS, BoidsParams
from flockzoo.baselines.perception import Sensing
from flockzoo.nets.paper import PaperActor, square_side
from flockzoo.nets.residual import ResidualBoidsNet

GROUP = "robot"
OBS_KEY = (GROUP, "observation")
ACTION_KEY = (GROUP, "action")
STATE_KEY = "state"

DeviceLike = torch.device | str | None

__all__ = [
    "ACTION_DIM",
    "ACTION_KEY",
    "GROUP",
    "OBS_KEY",
    "STATE_KEY",
    "PaperActor",
    "ResidualBoidsNet",
    "SharedActorNet",
    "make_paper_actor",
    "make_residual_actor",
    "make_shared_actor",
    "square_side",
]


def make_shared_actor(
    obs_dim: int,
    n_agents: int,
    hidden: tuple[int, ...] = (256, 256),
    device: DeviceLike = None,
) -> TensorDictModule:
    """The decentralized actor: `("robot", "observation")` -> `("robot", "action")`.

    `actor.module` is the [`SharedActorNet`][flockzoo.models.SharedActorNet], so a trained actor's
    weights are that net's weights (what
    [`flockzoo.export.export_actor`][flockzoo.export.export_actor] writes). `n_agents` does not
    change the parameters (they are shared); it is checked so a builder passing the env's sizes
    fails early on nonsense.
    """
    if n_agents < 1:
        raise ValueError(f"n_agents must be >= 1, got {n_agents}")
    net = SharedActorNet(obs_dim, hidden)
    if device is not None:
        net = net.to(device)
    return TensorDictModule(net, in_keys=[OBS_KEY], out_keys=[ACTION_KEY])


def make_residual_actor(
    obs_dim: int,
    sensing: Sensing,
    hidden: tuple[int, ...] = (256, 256),
    scale: float = 0.5,
    base: BoidsParams = TUNED_BOIDS,
    safety_radius: float = 0.0,
    crowd_radius: float = 0.0,
    mirror: bool = False,
    device: DeviceLike = None,
) -> TensorDictModule:
    """The residual actor: `("robot", "observation")` -> `("robot", "action")`, the tuned
    boids plus a bounded learned correction
    ([`ResidualBoidsNet`][flockzoo.nets.residual.ResidualBoidsNet]); `actor.module` is that net."""
    net = ResidualBoidsNet(
        obs_dim, hidden, scale, base, sensing, safety_radius, crowd_radius, mirror
    )
    return residual_actor(net, device)


def residual_actor(net: ResidualBoidsNet, device: DeviceLike = None) -> TensorDictModule:
    """A built [`ResidualBoidsNet`][flockzoo.nets.residual.ResidualBoidsNet] (e.g. a card's,
    every option as it was saved) as the TorchRL residual actor."""
    if device is not None:
        net = net.to(device)
    return TensorDictModule(net, in_keys=[OBS_KEY], out_keys=[ACTION_KEY])


def make_paper_actor(
    n_agents: int, in_channels: int = 3, device: DeviceLike = None
) -> TensorDictModule:
    """The paper's CNN actor as a TensorDictModule: `"state"` -> `("robot", "action")`."""
    net = PaperActor(n_agents, in_channels)
    if device is not None:
        net = net.to(device)
    return TensorDictModule(net, in_keys=[STATE_KEY], out_keys=[ACTION_KEY])
