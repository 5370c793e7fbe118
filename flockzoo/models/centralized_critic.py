"""The default critic: centralized, with one Q per robot read at the robot's own cell.

Q_i(s, a, o_i, a_i) for robot i: the whole flock's state grid and joint action go through a
fully convolutional encoder (the paper's two 5x5 LeNet convolutions, no pooling, so the grid
keeps one feature vector per cell); robot i's head reads the encoder's vector at its own cell,
the mean vector over the grid (the flock context), its own observation and its own action.
This is MADDPG's per-agent centralized critic (Lowe et al., 2017, "Multi-Agent Actor-Critic
for Mixed Cooperative-Competitive Environments") with the parameters shared over robots, as
in parameter-sharing MARL (Gupta et al., 2017; Terry et al., 2020), and with the centralized
information entering through the paper's k x k x 3 grid instead of a concatenation.

Why per robot: a single team Q over n robots credits each robot's action with 1/n of one
scalar, and the paper's team critic does not learn at n = 9 or 100 (docs/results.md); with
per-robot rewards each head is credited with its own. Why the own observation as well: the
grid holds poses only, so what a robot's LiDAR sees (walls, the field's direction) reaches
the critic through the robot's own observation, the input the decentralized critic already
learns well from; the grid adds what no single robot can see (where the rest of the flock
is, and so when the episode will end). Any n works; one network serves every population.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from flockzoo._extras import missing_train_extra

try:
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.models", error) from error

from flockzoo.models.actors import ACTION_KEY, OBS_KEY, STATE_KEY, DeviceLike
from flockzoo.models.critics import (
    ROBOT_VALUE_KEY,
    broadcast_lead,
    cell_encoder,
    state_action_grids,
)
from flockzoo.nets.actor import ACTION_DIM, mlp_layers
from flockzoo.nets.paper import CONV2_CHANNELS
from flockzoo.task import grid_size


class CentralizedCritic(nn.Module):
    """(..., k, k, C) state grid, (..., n, D) observations, (..., n, 2) joint action ->
    (..., n, 1): robot i's Q in row i (module docstring).

    Encoder: the state grid with the joint action scattered onto it (C + 2 channels, as in
    [`CentralCritic`][flockzoo.models.CentralCritic]), conv 5x5 'same' -> 20, ReLU, conv 5x5
    'same' -> 50, ReLU. Head, per robot and shared: an MLP (`hidden`, ReLU) on [cell vector
    (50), grid mean (50), observation (D), action (2)] -> 1, linear (Q is a discounted sum).

    Args:
        n_agents: the default population (n is read from the action at every call, so one
            critic serves flocks of several sizes).
        obs_dim: D, the length of one robot's observation.
        state_channels: channels C of the state grid (3, or 4 with the occupancy option).
        hidden: the head's hidden widths.
    """

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        state_channels: int = 3,
        hidden: Sequence[int] = (256, 256),
    ) -> None:
        super().__init__()
        if n_agents < 1 or obs_dim < 1 or any(h < 1 for h in hidden):
            raise ValueError(
                f"n_agents, obs_dim and hidden widths must be >= 1, got {n_agents}, {obs_dim}, "
                f"{tuple(hidden)}"
            )
        self.n_agents = n_agents
        self.obs_dim = obs_dim
        self.state_channels = state_channels
        self.encoder = cell_encoder(state_channels)
        self.head = nn.Sequential(
            *mlp_layers(2 * CONV2_CHANNELS + obs_dim + ACTION_DIM, tuple(hidden), 1)
        )
        # the grid's columns of the head's first layer start at zero: the untrained critic is
        # a decentralized one (own observation and action), and the flock's grid enters as its
        # gradients find it useful, not as noise from the start
        with torch.no_grad():
            first = self.head[0]
            assert isinstance(first, nn.Linear)
            first.weight[:, : 2 * CONV2_CHANNELS].zero_()

    def forward(self, state: torch.Tensor, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """(..., k, k, C), (..., n, D), (..., n, 2) -> (..., n, 1); leading dims broadcast."""
        if obs.dim() < 2 or obs.shape[-1] != self.obs_dim:
            raise ValueError(
                f"observation must have shape (..., n, {self.obs_dim}), got {tuple(obs.shape)}"
            )
        n = action.shape[-2] if action.dim() >= 2 else self.n_agents
        k = grid_size(n)
        lead = broadcast_lead(broadcast_lead(state.shape[:-3], action.shape[:-2]), obs.shape[:-2])
        state = state.expand(*lead, *state.shape[-3:])
        s, a, _ = state_action_grids(
            state, action.expand(*lead, *action.shape[-2:]), n, k, self.state_channels
        )
        cells = self.encoder(torch.cat((s, a), dim=1))  # (N, 50, k, k)
        width = cells.shape[1]
        context = cells.mean(dim=(2, 3))  # (N, 50)
        own = cells.flatten(2)[:, :, :n].transpose(1, 2)  # (N, n, 50): robot i at cell i
        own = own.reshape(*lead, n, width)
        context = context.reshape(*lead, 1, width).expand(*lead, n, width)
        obs = obs.expand(*lead, n, self.obs_dim)
        action = action.expand(*lead, n, ACTION_DIM).to(obs.dtype)
        return self.head(torch.cat((own, context, obs, action), dim=-1))


def make_centralized_critic(
    n_agents: int,
    obs_dim: int,
    state_channels: int = 3,
    hidden: Sequence[int] = (256, 256),
    device: DeviceLike = None,
) -> TensorDictModule:
    """[`CentralizedCritic`][flockzoo.models.CentralizedCritic] as a TensorDictModule:
    `"state"`, `("robot", "observation")`, `("robot", "action")` ->
    `("robot", "state_action_value")`."""
    net = CentralizedCritic(n_agents, obs_dim, state_channels, hidden)
    if device is not None:
        net = net.to(device)
    return TensorDictModule(
        net, in_keys=[STATE_KEY, OBS_KEY, ACTION_KEY], out_keys=[ROBOT_VALUE_KEY]
    )
