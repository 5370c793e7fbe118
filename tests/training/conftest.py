"""Fixtures of the training tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from flockzoo.training import train
from tests.training.tiny import tiny


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A finished tiny run (2 epochs), trained once per test module; copy it before changing it."""
    return train(tiny(tmp_path_factory.mktemp("runs"), "done")).run
