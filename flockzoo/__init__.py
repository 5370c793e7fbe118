"""flockzoo: multi-robot flocking environments (PettingZoo, TorchRL) and a DDPG pipeline.

[`flockzoo.flock_v1`][flockzoo.flock_v1] is the PettingZoo module of the default task (`env`,
`parallel_env`, `raw_env`; its docstring is the env card; `flockzoo.flock_v0` is the first
version, kept as it was); `flockzoo.parallel_env(...)` and `flockzoo.env(...)` are flock_v1's
`parallel_env` and `env`; [`flockzoo.batched.BatchedFlock`][flockzoo.batched.BatchedFlock] steps
many worlds as tensors. `flockzoo.scenarios`, `flockzoo.geometry` and the other core submodules are
attributes of the package (imported on first use).
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["FlockConfig", "__version__", "env", "parallel_env"]

from flockzoo.config import FlockConfig
from flockzoo.flock_v1 import env, parallel_env

_SUBMODULES = frozenset(
    {"baselines", "batched", "flock_v0", "geometry", "metrics", "render", "scenarios", "task"}
)
"""Submodules reachable as attributes after `import flockzoo` (`flockzoo.scenarios.names()`),
imported on first access so that `import flockzoo` itself stays light."""


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"flockzoo.{name}")
    raise AttributeError(f"module 'flockzoo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_SUBMODULES})
