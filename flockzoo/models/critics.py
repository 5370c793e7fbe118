"""The centralized critic Q(s, a): the paper's LeNet-like CNN over the state grid + joint action.

The paper gives the critic the same LeNet structure as the actor (section 3, Figure 3) but
does not say how the action enters it. Here the joint action is scattered onto the grid as
two more image channels, so each robot's action sits in the same cell as its pose and the
convolutions see (pose, action) pairs of neighbouring grid cells together.
"""

from __future__ import annotations

import torch
from torch import nn

from flockzoo._extras import missing_train_extra

try:
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.models", error) from error

from flockzoo.models.actors import ACTION_DIM, ACTION_KEY, STATE_KEY, DeviceLike
from flockzoo.nets.paper import (
    CONV1_CHANNELS,
    CONV2_CHANNELS,
    DENSE,
    KERNEL,
    LeNetTrunk,
    flatten_grid,
    pad_grid,
    padded_side,
)
from flockzoo.task import EMPTY_CELL, grid_size

VALUE_KEY = "state_action_value"

PAPER_CRITIC_PARAMETERS = 125_571
"""The critic size the paper reports; not reproducible from its description (see
[`CentralCritic`][flockzoo.models.CentralCritic])."""


def scatter_actions(action: torch.Tensor, k: int) -> torch.Tensor:
    """Joint action (..., n, 2) -> action grid (..., k, k, 2).

    Robot i's (vx, vy) goes to row i // k, column i % k, the cell that holds its pose in the
    state grid ([`flockzoo.task.state_grid`][flockzoo.task.state_grid]); cells without a robot hold
    0 ("no action"), which is also the centre of the action range.
    """
    n = action.shape[-2]
    if n > k * k:
        raise ValueError(f"{n} robots do not fit a {k} x {k} grid")
    lead = action.shape[:-2]
    cells = action.new_zeros((*lead, k * k, action.shape[-1]))
    cells[..., :n, :] = action
    return cells.reshape(*lead, k, k, action.shape[-1])


def broadcast_lead(a: torch.Size, b: torch.Size) -> torch.Size:
    """`torch.broadcast_shapes(a, b)` with a fast path for equal shapes, the case of every
    training batch: `broadcast_shapes` itself goes through torch's reference implementations,
    slow on the CPU next to a tuple compare, and runs several times per DDPG update
    (docs/performance.md)."""
    return a if a == b else torch.broadcast_shapes(a, b)


def state_action_grids(
    state: torch.Tensor, action: torch.Tensor, n_agents: int, k: int, state_channels: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Size]:
    """Broadcast (..., k, k, C) states and (..., n, 2) joint actions to common leading dims and
    return them as channels-first images (N, C, k, k), (N, 2, k, k) plus those leading dims."""
    if action.dim() < 2 or tuple(action.shape[-2:]) != (n_agents, ACTION_DIM):
        raise ValueError(
            f"action must have shape (..., {n_agents}, {ACTION_DIM}), got {tuple(action.shape)}"
        )
    lead = broadcast_lead(state.shape[:-3], action.shape[:-2])
    state = state.expand(*lead, *state.shape[-3:])
    action = action.expand(*lead, *action.shape[-2:]).to(state.dtype)
    s, _ = flatten_grid(state, k, state_channels, "state")
    a, _ = flatten_grid(scatter_actions(action, k), k, ACTION_DIM, "action")
    return s, a, lead


class CentralCritic(nn.Module):
    """Q(state, joint action): (..., k, k, C) and (..., n, 2) -> (..., 1).

    Input image, 5 channels for the default C = 3 (channels-last in the env, channels-first
    inside): 0 = x, 1 = y, 2 = theta (the env's state grid, empty cells -1), 3 = vx,
    4 = vy of the robot in that cell ([`scatter_actions`][flockzoo.models.scatter_actions], empty
    cells 0). Then the actor's LeNet trunk (conv 5x5 'same' -> 20, ReLU, max-pool 2, conv 5x5 'same'
    -> 50, ReLU, max-pool 2; 10 x 10 -> 2 x 2 x 50), dense 500 + ReLU, dense 1. The output is
    linear: Q is a discounted sum of rewards (each up to R_max = 200), and a sigmoid as on the actor
    would cap it at 1, below even the paper's reported Q of 2.0. Works for any n
    (k = ceil(sqrt(n)), unused cells empty); k < 4 is padded to 4 x 4 like the actor.

    Parameters at n = 100: conv1 5 x 25 x 20 + 20 = 2,520; conv2 20 x 25 x 50 + 50 = 25,050;
    dense 200 x 500 + 500 = 100,500; output 500 + 1 = 501; total **128,571**.

    The paper reports 125,571, which no critic with the stated stack can have: conv2, the
    200 -> 500 dense layer and a one-unit output alone hold 25,050 + 100,500 + 501 =
    126,051 > 125,571 parameters, before any first convolution (>= 520 parameters even for
    one input channel), and feeding the action into the dense part instead only adds more.
    Our count differs from the paper's in a single digit (128,571 vs 125,571), so a typo is a
    plausible explanation, but the paper does not say.

    Args:
        n_agents: population n (any n >= 1).
        state_channels: channels C of the state grid (3, or 4 with the occupancy option).
    """

    def __init__(self, n_agents: int, state_channels: int = 3) -> None:
        super().__init__()
        if n_agents < 1:
            raise ValueError(f"n_agents must be >= 1, got {n_agents}")
        self.n_agents = n_agents
        self.k = grid_size(n_agents)
        self.state_channels = state_channels
        self.side = padded_side(self.k)
        self.trunk = LeNetTrunk(state_channels + ACTION_DIM, self.side)
        self.head = nn.Sequential(
            nn.Linear(self.trunk.out_features, DENSE),
            nn.ReLU(),
            nn.Linear(DENSE, 1),
        )

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """(..., k, k, C), (..., n, 2) -> (..., 1); leading dims broadcast."""
        s, a, lead = state_action_grids(state, action, self.n_agents, self.k, self.state_channels)
        grid = torch.cat(
            (pad_grid(s, self.side, EMPTY_CELL), pad_grid(a, self.side, 0.0)), dim=1
        )  # (N, C + 2, side, side)
        return self.head(self.trunk(grid)).reshape(*lead, 1)


def make_critic(
    n_agents: int, state_channels: int = 3, device: DeviceLike = None
) -> TensorDictModule:
    """The critic as a TensorDictModule.

    `"state"`, `("robot", "action")` -> `"state_action_value"` (..., 1), the key
    TorchRL's DDPG loss reads.
    """
    net = CentralCritic(n_agents, state_channels)
    if device is not None:
        net = net.to(device)
    return TensorDictModule(net, in_keys=[STATE_KEY, ACTION_KEY], out_keys=[VALUE_KEY])


ROBOT_VALUE_KEY = ("robot", VALUE_KEY)


def cell_encoder(state_channels: int) -> nn.Sequential:
    """The per-robot critics' encoder of the state grid with the joint action on it (C + 2
    channels): the paper's two 5x5 convolutions (20, 50 channels), 'same' padding and no
    pooling, so every cell keeps its own feature vector (robot i's at cell i)."""
    pad = KERNEL // 2
    return nn.Sequential(
        nn.Conv2d(state_channels + ACTION_DIM, CONV1_CHANNELS, KERNEL, padding=pad),
        nn.ReLU(),
        nn.Conv2d(CONV1_CHANNELS, CONV2_CHANNELS, KERNEL, padding=pad),
        nn.ReLU(),
    )


class PerRobotCritic(nn.Module):
    """One Q per robot from the whole flock: (..., k, k, C), (..., n, 2) -> (..., n, 1).

    Beyond the paper. A single team Q over n robots gives each robot's action 1/n of the
    signal (credit assignment); this critic is still centralized, it sees every pose and
    action on the same 5-channel grid as [`CentralCritic`][flockzoo.models.CentralCritic], but it is
    fully convolutional: two 5x5 'same' convolutions (20, 50 channels, no pooling) keep one feature
    vector per cell, the mean over the grid is appended to every cell (the flock context),
    and a per-cell head (1x1 convolutions 100 -> 64 -> 1) gives robot i's Q in its cell.
    Trained on per-robot rewards (`per_agent_reward=True`) it is MADDPG's per-agent
    centralized critic with parameters shared over robots; any n works.
    """

    def __init__(self, n_agents: int, state_channels: int = 3, hidden: int = 64) -> None:
        super().__init__()
        if n_agents < 1:
            raise ValueError(f"n_agents must be >= 1, got {n_agents}")
        self.n_agents = n_agents
        self.k = grid_size(n_agents)
        self.state_channels = state_channels
        self.features = cell_encoder(state_channels)
        self.head = nn.Sequential(
            nn.Conv2d(2 * CONV2_CHANNELS, hidden, 1),
            nn.ReLU(),
            nn.Conv2d(hidden, 1, 1),
        )

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """(..., k, k, C), (..., n, 2) -> (..., n, 1); leading dims broadcast.

        n is read from the action, not fixed at construction (`n_agents` is only the
        default population), so one critic serves flocks of several sizes in a run."""
        n = action.shape[-2] if action.dim() >= 2 else self.n_agents
        k = grid_size(n)
        s, a, lead = state_action_grids(state, action, n, k, self.state_channels)
        cells = self.features(torch.cat((s, a), dim=1))  # (N, 50, k, k)
        context = cells.mean(dim=(2, 3), keepdim=True).expand_as(cells)
        q = self.head(torch.cat((cells, context), dim=1))  # (N, 1, k, k)
        q = q.flatten(1)[:, :n]  # robot i at cell i (row-major)
        return q.reshape(*lead, n, 1)


def make_per_robot_critic(
    n_agents: int, state_channels: int = 3, device: DeviceLike = None
) -> TensorDictModule:
    """[`PerRobotCritic`][flockzoo.models.PerRobotCritic] as a TensorDictModule: ->
    `("robot", "state_action_value")`."""
    net = PerRobotCritic(n_agents, state_channels)
    if device is not None:
        net = net.to(device)
    return TensorDictModule(net, in_keys=[STATE_KEY, ACTION_KEY], out_keys=[ROBOT_VALUE_KEY])
