"""Helpers of the resume tests: kill a run after an epoch, compare runs row by row."""

from __future__ import annotations

import pytest

from flockzoo.training import TrainConfig, train
from flockzoo.training import loop as training_loop


def train_until_killed(config: TrainConfig, after_epoch: int, monkeypatch) -> None:
    """Train ``config`` and die right after epoch ``after_epoch``'s checkpoint is written,
    as a process killed at that moment would."""
    original = training_loop.save_checkpoint

    def save_then_die(run, epoch, cfg, state):
        path = original(run, epoch, cfg, state)
        if epoch == after_epoch:
            raise KeyboardInterrupt
        return path

    with monkeypatch.context() as patch:
        patch.setattr(training_loop, "save_checkpoint", save_then_die)
        with pytest.raises(KeyboardInterrupt):
            train(config)


def comparable(rows: list[dict]) -> list[dict]:
    """A run's rows without the wall time, which no two runs share, with NaN (an epoch without
    an evaluation, a time to goal without a success) as a string so that equal rows compare
    equal."""
    return [{k: "nan" if v != v else v for k, v in r.items() if k != "wall_time"} for r in rows]
