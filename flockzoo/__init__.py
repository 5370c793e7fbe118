"""flockzoo: multi-robot flocking environments (PettingZoo, TorchRL) and a DDPG pipeline.

``flockzoo.parallel_env(...)`` returns the PettingZoo ``ParallelEnv``; ``flockzoo.env(...)`` the
AEC version with the same arguments; :class:`flockzoo.batched.BatchedFlock` steps many worlds
as tensors. ``flockzoo.scenarios``, ``flockzoo.geometry`` and the other core submodules are
attributes of the package (imported on first use).
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["FlockConfig", "__version__", "env", "parallel_env"]

from flockzoo.config import FlockConfig

_SUBMODULES = frozenset(
    {"baselines", "batched", "geometry", "metrics", "render", "scenarios", "task"}
)
"""Submodules reachable as attributes after ``import flockzoo`` (``flockzoo.scenarios.names()``),
imported on first access so that ``import flockzoo`` itself stays light."""


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"flockzoo.{name}")
    raise AttributeError(f"module 'flockzoo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_SUBMODULES})


def parallel_env(
    n_agents: int = 9,
    scenario: Any = "open",
    max_cycles: int = 1000,
    render_mode: str | None = None,
    **options: Any,
):
    """The flocking ``ParallelEnv`` (see :mod:`flockzoo.envs.pettingzoo` for the env card)."""
    from flockzoo.envs.pettingzoo import FlockParallelEnv

    return FlockParallelEnv(
        n_agents=n_agents,
        scenario=scenario,
        max_cycles=max_cycles,
        render_mode=render_mode,
        **options,
    )


def env(
    n_agents: int = 9,
    scenario: Any = "open",
    max_cycles: int = 1000,
    render_mode: str | None = None,
    **options: Any,
):
    """The AEC version of :func:`parallel_env`, same arguments.

    Each agent's action is checked at its own ``step`` (a bad one raises ``ValueError``
    naming that agent and leaves the env usable).
    """
    from flockzoo.envs.pettingzoo import aec_env

    return aec_env(parallel_env(n_agents, scenario, max_cycles, render_mode=render_mode, **options))
