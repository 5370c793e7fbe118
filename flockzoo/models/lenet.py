"""The LeNet-like convolutional trunk the paper uses for both its actor and its critic.

Paper, section 3: two 5x5 convolutions (20 then 50 channels), each followed by ReLU and a
2x2 max-pool, "bringing the dimensionality to a (2,2,50) array", then a dense layer of 500.
With 'same' padding and floor pooling a 10 x 10 grid (n = 100) goes 10 -> 5 -> 2, which is
exactly that (2, 2, 50) array, and it is the only reading under which the actor has the
paper's 227,270 parameters.

Small grids: for k < 4 the second pool would leave a 0-wide map (3 -> 1 -> 0), so grids are
padded on the bottom/right up to `MIN_GRID` x `MIN_GRID` before the convolutions
(the padding value is chosen by the caller: the state's empty-cell value, 0 for actions). The
padded cells then look like empty grid cells, which the networks already see whenever n is
not a perfect square. Kept in its own module because the actor and critic share it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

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
