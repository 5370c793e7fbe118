"""Tiny training runs shared by the training tests: a 2-epoch, 9-robot config that trains in
seconds, and a digest of a run folder (to prove a command left it unchanged)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from flockzoo.training import TrainConfig

TINY = dict(
    agents=9,
    epochs=2,
    steps_per_epoch=40,
    update_every=20,
    warmup_steps=20,
    max_cycles=30,
    progress=False,
)


def tiny(tmp_path: Path, name: str, **overrides) -> TrainConfig:
    """The tiny config with ``overrides``, writing to ``tmp_path / name``."""
    return TrainConfig(**{**TINY, **overrides, "out": str(tmp_path / name)})


def folder_digest(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder``, by relative path."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }
