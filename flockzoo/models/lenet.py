"""The LeNet-like trunk of the paper's actor and critic: re-exported from
`flockzoo.nets.paper`, its torch-only home (so that the shipped paper actor
loads without TensorDict). Kept so `from flockzoo.models.lenet import LeNetTrunk` still works.
"""

from __future__ import annotations

from flockzoo.nets.paper import (
    CONV1_CHANNELS,
    CONV2_CHANNELS,
    DENSE,
    KERNEL,
    MIN_GRID,
    LeNetTrunk,
    flatten_grid,
    pad_grid,
    padded_side,
)

__all__ = [
    "CONV1_CHANNELS",
    "CONV2_CHANNELS",
    "DENSE",
    "KERNEL",
    "MIN_GRID",
    "LeNetTrunk",
    "flatten_grid",
    "pad_grid",
    "padded_side",
]
