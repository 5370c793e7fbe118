"""The paper's centralized CNN actor in plain torch: state grid -> every robot's action.

Why a module of its own: [`flockzoo.models`][flockzoo.models] builds TorchRL modules and so imports
TensorDict, but a shipped actor ([`flockzoo.pretrained`][flockzoo.pretrained]) must run on the base
install. [`PaperActor`][flockzoo.models.PaperActor] is the network both use
([`flockzoo.models.make_paper_actor`][flockzoo.models.make_paper_actor] wraps it for TorchRL; it is
re-exported as `flockzoo.models.PaperActor`), and
`LeNetTrunk` is the convolutional trunk it shares with the
centralized critics (`flockzoo.models.critics`).

The LeNet-like trunk (paper, section 3): two 5x5 convolutions (20 then 50 channels), each
followed by ReLU and a 2x2 max-pool, "bringing the dimensionality to a (2,2,50) array", then a
dense layer of 500. With 'same' padding and floor pooling a 10 x 10 grid (n = 100) goes
10 -> 5 -> 2, which is exactly that (2, 2, 50) array, and it is the only reading under which the
actor has the paper's 227,270 parameters.

Small grids: for k < 4 the second pool would leave a 0-wide map (3 -> 1 -> 0), so grids are
padded on the bottom/right up to `MIN_GRID` x `MIN_GRID` before the convolutions (the padding
value is chosen by the caller: the state's empty-cell value, 0 for actions). The padded cells
then look like empty grid cells, which the networks already see whenever n is not a perfect
square.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from flockzoo.nets.actor import ACTION_DIM
from flockzoo.task import EMPTY_CELL

MIN_GRID = 4
"""Smallest grid side the trunk accepts: 4 -> 2 -> 1 after the two pools."""

CONV1_CHANNELS = 20
CONV2_CHANNELS = 50
KERNEL = 5
DENSE = 500


def padded_side(k: int) -> int:
    """Side of the grid the trunk actually convolves: `max(k, MIN_GRID)`."""
    return max(k, MIN_GRID)


def pad_grid(grid: torch.Tensor, side: int, value: float) -> torch.Tensor:
    """Pad (N, C, k, k) on the bottom and right to (N, C, side, side) with `value`.

    Bottom/right keeps robot i at row i // k, column i % k of the padded grid, so the
    padding reads as extra empty cells after the last robot.
    """
    extra = side - grid.shape[-1]
    if extra <= 0:
        return grid
    return F.pad(grid, (0, extra, 0, extra), value=value)


class LeNetTrunk(nn.Module):
    """conv5x5(20, same) -> ReLU -> maxpool2 -> conv5x5(50, same) -> ReLU -> maxpool2 -> flat.

    Args:
        in_channels: channels C of the (N, C, side, side) input.
        side: grid side after padding (>= `MIN_GRID`); fixes `out_features`,
            which is computed from a dummy forward so it is right for every k.
    """

    def __init__(self, in_channels: int, side: int) -> None:
        super().__init__()
        if side < MIN_GRID:
            raise ValueError(f"grid side must be >= {MIN_GRID} (pad it first), got {side}")
        pad = KERNEL // 2  # 'same' padding for an odd kernel
        self.layers = nn.Sequential(
            nn.Conv2d(in_channels, CONV1_CHANNELS, KERNEL, padding=pad),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(CONV1_CHANNELS, CONV2_CHANNELS, KERNEL, padding=pad),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Flatten(),
        )
        with torch.no_grad():
            dummy = torch.zeros(1, in_channels, side, side)
            self.out_features: int = int(self.layers(dummy).shape[-1])
        self.in_channels = in_channels
        self.side = side

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        """(N, C, side, side) -> (N, out_features)."""
        return self.layers(grid)


def flatten_grid(
    grid: torch.Tensor, k: int, channels: int, name: str
) -> tuple[torch.Tensor, torch.Size]:
    """Channels-last (..., k, k, C) -> channels-first (N, C, k, k) and the leading shape.

    The env stores the grid channels-last like an image file; convolutions want them first.
    Raises `ValueError` naming `name` when the trailing shape is not (k, k, C).
    """
    if grid.dim() < 3 or tuple(grid.shape[-3:]) != (k, k, channels):
        raise ValueError(
            f"{name} must have shape (..., {k}, {k}, {channels}), got {tuple(grid.shape)}"
        )
    lead = grid.shape[:-3]
    flat = grid.reshape(-1, k, k, channels).permute(0, 3, 1, 2)
    return flat, lead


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
