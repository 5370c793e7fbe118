"""DDPG training on flockzoo with TorchRL: config, builders, loop, checkpoints, logs."""

from flockzoo.training.checkpoint import CheckpointError
from flockzoo.training.config import Derived, TrainConfig
from flockzoo.training.loop import RunResult, train

__all__ = ["CheckpointError", "Derived", "RunResult", "TrainConfig", "train"]
