"""Peer simulators timed the same way as flockzoo: MPE2 ``simple_spread`` and VMAS ``flocking``.

Both are optional dependencies (the ``bench`` extra pins the versions the tables in
docs/performance.md were measured with). Install them pinning the torch already there, or pip
may swap the CPU build for a multi-GB CUDA one::

    pip install mpe2 vmas torch==2.13.0

A missing one raises ``ImportError`` with that hint. MPE2 renamed its spread environment
between releases (``simple_spread_v3`` up to mpe2 1.1.x, ``simple_spread_v4`` from 1.2.0); the
newest one present is used, and :func:`peer_versions` records which, so a table always says
what it was measured against.

What one timed step is, and what is left out:

- MPE2: one ``ParallelEnv.step(actions)``, a dict of N continuous actions, float32 in the
  action space ``Box(0, 1, (5,))``. Out-of-space actions (float64, or [-1, 1]) would make the
  ``ClipOutOfBoundsWrapper`` clip and log a warning per agent per step, which costs up to about
  half the throughput at N = 9; we time the env, not its warnings. The env is built with
  ``max_cycles=10**9`` so no episode ends in a run; should one end, the ``reset`` is done inside
  the timed step and counted in ``resets``.
- VMAS: one ``env.step(actions)``, a list of n tensors [B, 2] in ``[-u_range, u_range]``.
  ``max_steps=None`` and ``flocking`` never terminates, so there are no resets (VMAS does not
  auto-reset anyway).

Actions are drawn before timing into a pool of ``ACTION_POOL`` sets that the steps cycle
through. Construction and the first reset are never timed.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import itertools
import math
import os

import numpy as np
import torch
from _timing import Result, measure

# Time the compiled kernels, never the torch fallback a cold numba cache gives the PettingZoo
# env (flockzoo.sim._warm): after any kernel edit the cache is cold until recompiled, and the
# PettingZoo cases would otherwise time torch without saying so. bench_cold_start.py, which
# measures that fallback, does not import this module.
os.environ.setdefault("FLOCKZOO_COLD_START", "compile")

ACTION_POOL = 32
"""Pre-drawn action sets each benchmark cycles through."""
WARMUP = 3
"""Untimed steps before the first repeat."""


def require(module: str) -> None:
    """Import ``module`` or raise ``ImportError`` with the install hint."""
    try:
        __import__(module)
    except ImportError as e:
        torch_pin = torch.__version__.split("+")[0]
        raise ImportError(
            f"benchmark peer '{module}' is not installed: pip install {module} torch=={torch_pin}"
        ) from e


SPREAD_MODULES = ("simple_spread_v4", "simple_spread_v3")
"""MPE2's spread environment under its successive names, newest first."""


def spread_module() -> tuple[str, object]:
    """(name, module) of the newest MPE2 spread environment installed.

    Raises ``ImportError`` with the install hint when mpe2 is missing, or naming the versions
    tried when this mpe2 has none of them.
    """
    require("mpe2")
    for name in SPREAD_MODULES:
        try:
            return name, importlib.import_module(f"mpe2.{name}")
        except ModuleNotFoundError:
            continue
    raise ImportError(
        f"mpe2 {_version('mpe2')} has none of {', '.join(SPREAD_MODULES)}; "
        "install a tested version: pip install 'flockzoo[bench]'"
    )


def _version(dist: str) -> str | None:
    """Installed version of distribution ``dist``, or None."""
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def peer_versions() -> dict[str, str]:
    """What the peer cases run on: mpe2 and vmas versions and the spread module, or
    "not installed" (written next to every benchmark table)."""
    mpe2, vmas = _version("mpe2"), _version("vmas")
    spread = "n/a"
    if mpe2 is not None:
        try:
            spread = spread_module()[0]
        except ImportError as e:
            spread = f"none ({e})"
    return {
        "mpe2": mpe2 or "not installed",
        "mpe2 spread env": spread,
        "vmas": vmas or "not installed",
    }


class ParallelEnvCase:
    """A PettingZoo ParallelEnv stepped through a pre-drawn pool of action dicts.

    Subclasses set ``self.env`` (reset) and ``self._actions`` (an endless iterator of action
    dicts). A step is one ``env.step``, plus a ``reset()`` if the episode ended (counted)."""

    env: object
    _actions: object
    resets: int

    def step(self) -> None:
        _, _, terminations, truncations, _ = self.env.step(next(self._actions))
        if not self.env.agents or any(terminations.values()) or any(truncations.values()):
            self.env.reset()
            self.resets += 1

    def close(self) -> None:
        self.env.close()


class MPE2SimpleSpread(ParallelEnvCase):
    """MPE2 ``simple_spread`` (N agents, N landmarks) through the ParallelEnv API: the
    newest of ``simple_spread_v4`` / ``_v3`` installed (``self.module`` says which)."""

    name = "MPE2 simple_spread (PZ)"

    def __init__(self, n_agents: int, seed: int = 0) -> None:
        self.module, spread = spread_module()
        self.n_agents, self.num_envs, self.resets = n_agents, 1, 0
        self.env = spread.parallel_env(N=n_agents, max_cycles=10**9, continuous_actions=True)
        self.env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        pool = []
        for _ in range(ACTION_POOL):
            actions = {}
            for agent in self.env.possible_agents:
                space = self.env.action_space(agent)
                actions[agent] = rng.uniform(space.low, space.high).astype(space.dtype)
            pool.append(actions)
        self._actions = itertools.cycle(pool)


VMAS_SPAWN_DISTANCE = 0.15
"""[m] VMAS ``flocking``'s default least distance between spawned entities."""
VMAS_SPAWN_FILL = 0.45
"""Share of VMAS's 2 m x 2 m arena the spawn exclusion discs may cover (random sequential
placement jams near 0.55)."""
VMAS_DEFAULT_SPAWN_MAX = 100
"""Agents up to which VMAS ``flocking`` runs with its own spawn distance (every case of
``bench_env.py``)."""


def vmas_spawn_options(n_agents: int) -> dict[str, float]:
    """Keyword arguments that let VMAS ``flocking`` spawn ``n_agents``: none up to
    ``VMAS_DEFAULT_SPAWN_MAX`` agents; beyond, a least distance shrunk so that the exclusion
    discs cover ``VMAS_SPAWN_FILL`` of the arena. Why: VMAS places entities one by one by
    rejection in a fixed 2 m x 2 m arena, and with its default distance of 0.15 m it cannot
    place 400 (its loop never ends). Its bodies (radius 0.05 m) then overlap at spawn, as they
    must: 1,000 of them cover 7.9 m^2."""
    if n_agents <= VMAS_DEFAULT_SPAWN_MAX:
        return {}
    entities = n_agents + 6  # the agents, 5 obstacles and the target
    distance = 2.0 * math.sqrt(VMAS_SPAWN_FILL * 4.0 / (math.pi * entities))
    return {"min_dist_between_entities": min(VMAS_SPAWN_DISTANCE, distance)}


class VMASFlocking:
    """VMAS ``flocking`` on CPU: n agents, one scripted target, 5 obstacles, 12-ray LiDAR."""

    name = "VMAS flocking"

    def __init__(self, n_agents: int, num_envs: int, seed: int = 0) -> None:
        require("vmas")
        import vmas

        self.n_agents, self.num_envs, self.resets = n_agents, num_envs, 0
        self.env = vmas.make_env(
            "flocking",
            num_envs=num_envs,
            device="cpu",
            continuous_actions=True,
            seed=seed,
            n_agents=n_agents,
            **vmas_spawn_options(n_agents),
        )
        self.env.reset()
        # The target is an agent with a scripted action, so it is not among the policy agents.
        assert self.env.n_agents == n_agents, (self.env.n_agents, n_agents)
        gen = torch.Generator().manual_seed(seed)
        pool = []
        for _ in range(ACTION_POOL):
            actions = []
            for agent in self.env.agents:
                size = self.env.get_agent_action_size(agent)
                u = torch.rand(num_envs, size, generator=gen) * 2 - 1  # [B, 2] in [-1, 1]
                actions.append(u * agent.u_range)
            pool.append(actions)
        self._actions = itertools.cycle(pool)

    def step(self) -> None:
        self.env.step(next(self._actions))

    def close(self) -> None:
        pass


def mpe2_simple_spread(n_agents: int, n_steps: int, repeats: int, seed: int = 0) -> Result:
    """Throughput of MPE2 ``simple_spread`` (v4 or v3, whichever is installed) with
    N = ``n_agents`` (B = 1)."""
    return measure(MPE2SimpleSpread(n_agents, seed), n_steps, repeats, WARMUP)


def vmas_flocking(
    n_agents: int, num_envs: int, n_steps: int, repeats: int, seed: int = 0
) -> Result:
    """Throughput of VMAS ``flocking`` with n = ``n_agents`` in B = ``num_envs`` worlds."""
    return measure(VMASFlocking(n_agents, num_envs, seed), n_steps, repeats, WARMUP)
