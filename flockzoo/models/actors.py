"""Actors: the decentralized shared-parameter MLP (default) and the paper's centralized CNN.

Both write `("robot", "action")` (..., n, 2) in [-1, 1], the body-frame desired velocity
the env expects (SPEC section 7).

* [`SharedActorNet`][flockzoo.models.SharedActorNet] /
  [`make_shared_actor`][flockzoo.models.make_shared_actor]: one MLP applied to every robot's local
  observation. It is what a real robot runs (it needs only its own LiDAR and odometry), it works for
  any n, and [`flockzoo.export.export_actor`][flockzoo.export.export_actor] writes it to a file. A
  plain per-robot MLP rather than `torchrl.modules.MultiAgentMLP` because the trained weights must
  be a module that maps ONE robot's observation to its action.
* [`PaperActor`][flockzoo.models.PaperActor] /
  [`make_paper_actor`][flockzoo.models.make_paper_actor]: the paper's LeNet-like CNN over the global
  k x k x 3 state grid, producing all 2n actions at once (section 3). Faithful to the paper but
  centralized, so it needs n = k^2 and cannot run on a single robot.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from flockzoo._extras import missing_train_extra
from flockzoo.actor_net import ACTION_DIM, SharedActorNet

try:
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.models", error) from error

from flockzoo.models.lenet import (
    DENSE,
    LeNetTrunk,
    flatten_grid,
    pad_grid,
    padded_side,
)
from flockzoo.task import EMPTY_CELL

GROUP = "robot"
OBS_KEY = (GROUP, "observation")
ACTION_KEY = (GROUP, "action")
STATE_KEY = "state"

DeviceLike = torch.device | str | None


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


def square_side(n_agents: int) -> int:
    """k with k * k == n_agents; `ValueError` for a non-square population."""
    if n_agents < 1:
        raise ValueError(f"n_agents must be >= 1, got {n_agents}")
    k = math.isqrt(n_agents)
    if k * k != n_agents:
        raise ValueError(
            f"the paper actor needs a square population n = k^2, got n={n_agents}; "
            "use the shared actor (make_shared_actor)"
        )
    return k


class PaperActor(nn.Module):
    """The paper's centralized actor: state grid (..., k, k, C) -> actions (..., n, 2).

    Layout (section 3 and Figure 2): LeNet trunk (conv 5x5 'same' -> 20, ReLU, max-pool 2,
    conv 5x5 'same' -> 50, ReLU, max-pool 2; 10x10 -> 2x2x50 = 200), dense 500 + ReLU,
    dense 2n + sigmoid. The sigmoid output y in [0, 1] becomes the action 2y - 1 in [-1, 1],
    and robot i's pair is outputs [2i, 2i + 1] (row-major like the grid).

    Parameters at n = 100 (C = 3): 1,520 + 25,050 + 100,500 + 100,200 = 227,270, the
    paper's count. Grids with k < 4 are padded with the env's empty-cell value (-1) up to
    4 x 4 (see `flockzoo.models.lenet`), so n = 1, 4, 9 work too.

    Args:
        n_agents: population n; must be a perfect square (the paper's encoding).
        in_channels: channels C of the state grid (3, or 4 with the occupancy option).
    """

    def __init__(self, n_agents: int, in_channels: int = 3) -> None:
        super().__init__()
        self.k = square_side(n_agents)
        self.n_agents = n_agents
        self.in_channels = in_channels
        self.side = padded_side(self.k)
        self.trunk = LeNetTrunk(in_channels, self.side)
        self.head = nn.Sequential(
            nn.Linear(self.trunk.out_features, DENSE),
            nn.ReLU(),
            nn.Linear(DENSE, ACTION_DIM * n_agents),
            nn.Sigmoid(),
        )

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """(..., k, k, C) -> (..., n, 2) in [-1, 1]."""
        grid, lead = flatten_grid(state, self.k, self.in_channels, "state")
        grid = pad_grid(grid, self.side, EMPTY_CELL)
        y = self.head(self.trunk(grid))  # (N, 2n) in [0, 1]
        return (2.0 * y - 1.0).reshape(*lead, self.n_agents, ACTION_DIM)


def make_paper_actor(
    n_agents: int, in_channels: int = 3, device: DeviceLike = None
) -> TensorDictModule:
    """The paper's CNN actor as a TensorDictModule: `"state"` -> `("robot", "action")`."""
    net = PaperActor(n_agents, in_channels)
    if device is not None:
        net = net.to(device)
    return TensorDictModule(net, in_keys=[STATE_KEY], out_keys=[ACTION_KEY])
