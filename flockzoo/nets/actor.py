"""The shared actor's network in plain torch: one robot's observation -> its action.

Why a module of its own: [`flockzoo.models`][flockzoo.models] builds TorchRL modules and so imports
TensorDict, but a trained or shipped actor ([`flockzoo.pretrained`][flockzoo.pretrained], exported
files) must run on the base install. This network is the one both use;
[`flockzoo.models.make_shared_actor`][flockzoo.models.make_shared_actor] wraps it for TorchRL.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

ACTION_DIM = 2
"""Outputs per robot: desired forward and lateral velocity / v_max."""


def mlp_layers(width_in: int, hidden: Sequence[int], width_out: int) -> list[nn.Module]:
    """Linear + ReLU per hidden width, then a linear output layer (no output activation)."""
    layers: list[nn.Module] = []
    width = width_in
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    return [*layers, nn.Linear(width, width_out)]


def zero_output_mlp(width_in: int, hidden: Sequence[int], width_out: int) -> nn.Sequential:
    """`mlp_layers` then tanh, with the output layer's weights and bias at zero: it outputs 0
    for every input until trained, so a learned correction of (or gain on) a scripted law
    starts as the law itself, and the hidden layers keep their random initialisation."""
    net = nn.Sequential(*mlp_layers(width_in, hidden, width_out), nn.Tanh())
    last = net[-2]
    assert isinstance(last, nn.Linear)
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)
    return net


class SharedActorNet(nn.Module):
    """One robot's policy: observation (..., obs_dim) -> action (..., 2) in [-1, 1].

    An MLP (ReLU hidden layers, tanh output so the action is bounded like the env's action
    spec). Applied on the last dimension only, so a (..., n, obs_dim) tensor gives every
    robot the same parameters and robot i's action depends on robot i's observation alone.

    Args:
        obs_dim: length D of one robot's observation (`lidar_beams + 4` by default).
        hidden: widths of the hidden layers.
        action_dim: outputs per robot (2: desired forward and lateral velocity).
    """

    def __init__(
        self, obs_dim: int, hidden: Sequence[int] = (256, 256), action_dim: int = ACTION_DIM
    ) -> None:
        super().__init__()
        if obs_dim < 1 or action_dim < 1:
            raise ValueError(f"obs_dim and action_dim must be >= 1, got {obs_dim}, {action_dim}")
        if any(h < 1 for h in hidden):
            raise ValueError(f"hidden widths must be >= 1, got {tuple(hidden)}")
        self.mlp = nn.Sequential(*mlp_layers(obs_dim, hidden, action_dim), nn.Tanh())
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.hidden = tuple(int(h) for h in hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., obs_dim) -> (..., action_dim); also (obs_dim,) -> (action_dim,)."""
        if obs.shape[-1] != self.obs_dim:
            # Written TorchScript-compatibly: the exported file keeps this check.
            raise ValueError(
                "observation must end in obs_dim="
                + str(self.obs_dim)
                + ", got last dim "
                + str(obs.shape[-1])
            )
        return self.mlp(obs)
