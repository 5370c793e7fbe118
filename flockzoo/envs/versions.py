"""The functions of a versioned env module (`flockzoo.flock_v0`, `flockzoo.flock_v1`).

PettingZoo's layout: each version is a module with `env`, `parallel_env` and `raw_env`
taking the same arguments. They differ only in the task version they build, so they are
made here once per version instead of being written out twice.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the adapter imports pettingzoo and torch: only when an env is made
    from collections.abc import Callable

    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    from flockzoo.envs.pettingzoo import FlockAECEnv, FlockParallelEnv
    from flockzoo.geometry import Scenario


def versioned_options(version: int, options: dict[str, Any]) -> dict[str, Any]:
    """`options` with `version` set; another version named in them is an error (an env of
    `flock_v1` that silently ran flock_v0 would publish wrong numbers).

    Raises:
        ValueError: `options["version"]` is given and differs from `version`.
    """
    given = options.get("version", version)
    if given != version:
        raise ValueError(
            f"flock_v{version} builds version {version} envs; got version={given!r} "
            f"(use flockzoo.flock_v{given} for that version)"
        )
    return {**options, "version": version}


def module_functions(
    version: int,
) -> tuple[
    Callable[..., FlockParallelEnv],
    Callable[..., FlockAECEnv],
    Callable[..., OrderEnforcingWrapper],
]:
    """(parallel_env, raw_env, env) of task `version`."""

    def parallel_env(
        n_agents: int = 9,
        scenario: str | Scenario | Any = "open",
        max_cycles: int = 1000,
        render_mode: str | None = None,
        **options: Any,
    ) -> FlockParallelEnv:
        """The flocking `ParallelEnv` (the module docstring is the env card)."""
        from flockzoo.envs.pettingzoo import FlockParallelEnv

        return FlockParallelEnv(
            n_agents=n_agents,
            scenario=scenario,
            max_cycles=max_cycles,
            render_mode=render_mode,
            **versioned_options(version, options),
        )

    def raw_env(
        n_agents: int = 9,
        scenario: str | Scenario | Any = "open",
        max_cycles: int = 1000,
        render_mode: str | None = None,
        **options: Any,
    ) -> FlockAECEnv:
        """The AEC env without PettingZoo's wrappers; same arguments as `parallel_env`.

        Each agent's action is checked at its own `step` (a bad one raises `ValueError`
        naming that agent and leaves the env usable).
        """
        from flockzoo.envs.pettingzoo import FlockAECEnv

        return FlockAECEnv(
            parallel_env(n_agents, scenario, max_cycles, render_mode=render_mode, **options)
        )

    def env(
        n_agents: int = 9,
        scenario: str | Scenario | Any = "open",
        max_cycles: int = 1000,
        render_mode: str | None = None,
        **options: Any,
    ) -> OrderEnforcingWrapper:
        """The AEC env (`raw_env` in PettingZoo's `OrderEnforcingWrapper`); same arguments.

        Each agent's action is checked at its own `step` (a bad one raises `ValueError`
        naming that agent and leaves the env usable).
        """
        from pettingzoo.utils.wrappers import OrderEnforcingWrapper

        return OrderEnforcingWrapper(
            raw_env(n_agents, scenario, max_cycles, render_mode=render_mode, **options)
        )

    module = f"flockzoo.flock_v{version}"
    for function in (parallel_env, raw_env, env):
        function.__module__ = module
        function.__qualname__ = function.__name__
    return parallel_env, raw_env, env
