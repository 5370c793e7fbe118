"""A decentralized critic: Q_i(o_i, a_i) from one robot's own observation and action.

Beyond the paper (whose critic is centralized). With per-robot rewards
(`per_agent_reward=True`) robot i's reward is a function of its own heading error, which
its observation holds, so its own (observation, action) already carries what the reward
depends on; the other robots enter only through what its LiDAR sees. This is independent
DDPG (IDDPG) with parameters shared over robots. It never looks at the state grid, so it is
the same network at every population size, and the grid's index layout (robot i in cell i,
whatever its position) cannot mislead it.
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

from flockzoo.models.actors import ACTION_KEY, OBS_KEY, DeviceLike
from flockzoo.models.critics import ROBOT_VALUE_KEY, broadcast_lead
from flockzoo.nets.actor import ACTION_DIM, mlp_layers


class LocalCritic(nn.Module):
    """(..., n, D) observations, (..., n, 2) actions -> (..., n, 1) Q per robot.

    An MLP on the concatenated (observation, action) of each robot, applied on the last
    dimension (parameters shared over robots); linear output, since Q is a discounted sum.
    """

    def __init__(self, obs_dim: int, hidden: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        if obs_dim < 1 or any(h < 1 for h in hidden):
            raise ValueError(f"obs_dim and hidden widths must be >= 1, got {obs_dim}, {hidden}")
        self.obs_dim = obs_dim
        self.net = nn.Sequential(*mlp_layers(obs_dim + ACTION_DIM, hidden, 1))

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if obs.shape[-1] != self.obs_dim or action.shape[-1] != ACTION_DIM:
            raise ValueError(
                f"observation (..., {self.obs_dim}) and action (..., {ACTION_DIM}) expected, "
                f"got {tuple(obs.shape)} and {tuple(action.shape)}"
            )
        lead = broadcast_lead(obs.shape[:-1], action.shape[:-1])
        obs = obs.expand(*lead, self.obs_dim)
        action = action.expand(*lead, ACTION_DIM).to(obs.dtype)
        return self.net(torch.cat((obs, action), dim=-1))


def make_local_critic(
    obs_dim: int, hidden: Sequence[int] = (256, 256), device: DeviceLike = None
) -> TensorDictModule:
    """[`LocalCritic`][flockzoo.models.LocalCritic] as a TensorDictModule: ->
    `("robot", "state_action_value")`."""
    net = LocalCritic(obs_dim, hidden)
    if device is not None:
        net = net.to(device)
    return TensorDictModule(net, in_keys=[OBS_KEY, ACTION_KEY], out_keys=[ROBOT_VALUE_KEY])
