"""DDPG training on flockzoo with TorchRL: config, builders, loop, checkpoints, logs.

[`TrainConfig`][flockzoo.training.TrainConfig], [`Derived`][flockzoo.training.Derived] and
[`CheckpointError`][flockzoo.training.CheckpointError] import with flockzoo's base install (the CLI
builds `flockzoo train --help` from the config); [`train`][flockzoo.training.train],
[`RunResult`][flockzoo.training.RunResult] and the submodules that build or run a model need the
`train` extra (`pip install "flockzoo[train]"`) and are imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from flockzoo.training.checkpoint import CheckpointError
from flockzoo.training.config import Derived, TrainConfig

if TYPE_CHECKING:
    from flockzoo.training.loop import RunResult, train

__all__ = ["CheckpointError", "Derived", "RunResult", "TrainConfig", "train"]

_FROM_LOOP = ("RunResult", "train")


def __getattr__(name: str) -> Any:
    """`train` and `RunResult` from `flockzoo.training.loop`, which needs TorchRL."""
    if name in _FROM_LOOP:
        from flockzoo.training import loop

        return getattr(loop, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
