"""PettingZoo adapter: a B = 1 view of :class:`flockzoo.batched.BatchedFlock`.

flockzoo_v0 — multi-robot flocking along a navigation path
===========================================================

Each robot ``robot_0`` ... ``robot_{n-1}`` is an agent. All of them act at once
(``ParallelEnv``); ``flockzoo.env(...)`` gives the AEC version.

Arguments:
    n_agents (int, 9): robots in the world.
    scenario (str | path | Scenario, "open"): registered name, GeoJSON file or Scenario.
    max_cycles (int, 1000): steps before truncation.
    render_mode (None | "rgb_array" | "human", None): what ``render()`` returns or shows.
    **options (Any): any :class:`flockzoo.config.FlockConfig` field, plus ``scenario_seed``,
        ``backend``, ``device``, ``dtype``. An unknown name raises ``TypeError``.

* Observation: ``Box(float32, (beams + 4,))``, index table in :mod:`flockzoo.task`.
* Action: ``Box(-1, 1, (2,), float32)``: desired body-frame velocity (vx, vy) / v_max.
* Reward: :func:`flockzoo.task.reward` (shared team reward by default).
* Episode end: every robot terminates when the flock centroid is in the goal region;
  truncation after ``max_cycles`` steps.
* State: ``state()`` is the k x k x 3 grid of :func:`flockzoo.task.state_grid`.
* Infos: each agent's info holds the flock metrics of :data:`flockzoo.batched.INFO_KEYS`,
  from ``reset`` on.

Version history: v0 — first release.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from flockzoo.batched import INFO_KEYS, BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.geometry import Scenario

AgentID = str


class FlockParallelEnv(ParallelEnv):
    """Flocking robots as a PettingZoo ``ParallelEnv`` (module docstring is the env card)."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "flockzoo_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        n_agents: int = 9,
        scenario: str | os.PathLike[str] | Scenario = "open",
        max_cycles: int = 1000,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.core = BatchedFlock(
            num_envs=1, n_agents=n_agents, scenario=scenario, max_cycles=max_cycles, **options
        )
        self.possible_agents: list[AgentID] = [f"robot_{i}" for i in range(n_agents)]
        self.agents: list[AgentID] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        low, high = self.core.layout.bounds(self.config)
        obs_space = spaces.Box(low=low, high=high, dtype=np.float32)
        act_space = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(
            low=-1.0, high=1.0, shape=self.core.state_shape, dtype=np.float32
        )
        self._viewer = None

    # --- PettingZoo API ---------------------------------------------------------------------
    def observation_space(self, agent: AgentID) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: AgentID) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[AgentID, np.ndarray], dict[AgentID, dict]]:
        obs = self.core.reset(seed=seed)[0].numpy()
        self.agents = list(self.possible_agents)
        observations = {a: obs[i] for i, a in enumerate(self.agents)}
        info = {k: float(v[0]) for k, v in self.core.info_now().items()}
        infos: dict[AgentID, dict] = {a: dict(info) for a in self.agents}
        return observations, infos

    def step(
        self, actions: dict[AgentID, Any]
    ) -> tuple[
        dict[AgentID, np.ndarray],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict],
    ]:
        if not self.agents:
            raise RuntimeError("step() called with no live agents: the episode ended; call reset()")
        action = self._action_array(actions)
        result = self.core.step(torch.from_numpy(action).unsqueeze(0))
        obs = result.obs[0].numpy()
        reward = result.reward[0].tolist()
        terminated = bool(result.terminated[0])
        truncated = bool(result.truncated[0])
        info = dict(zip(INFO_KEYS, result.info_table[0].tolist(), strict=True))
        agents = self.agents  # every robot is live until the episode ends for all
        observations = dict(zip(agents, obs, strict=True))
        rewards = dict(zip(agents, reward, strict=True))
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        infos = {a: dict(info) for a in agents}
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _action_array(self, actions: dict[AgentID, Any]) -> np.ndarray:
        """Validate the action dict before anything changes; (n, 2) float32.

        The common case (every live agent present, all well-formed) costs one conversion;
        anything else takes the per-agent path that names the offending agent.
        """
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict of agent name -> action, got {type(actions)}")
        if len(actions) == len(self.possible_agents) and actions.keys() == self._index.keys():
            try:
                out = np.asarray([actions[a] for a in self.possible_agents], dtype=np.float32)
            except (TypeError, ValueError):
                out = None
            if out is not None and out.shape == (len(self.possible_agents), 2):
                if np.isfinite(out).all():
                    return out
        return self._action_array_checked(actions)

    def _action_array_checked(self, actions: dict[AgentID, Any]) -> np.ndarray:
        out = np.zeros((len(self.possible_agents), 2), dtype=np.float32)
        for name, value in actions.items():
            index = self._index.get(name)
            if index is None:
                raise ValueError(
                    f"unknown agent {name!r}: agents are robot_0 ... robot_{len(self._index) - 1}"
                )
            try:
                array = np.asarray(value, dtype=np.float32)
            except (TypeError, ValueError) as error:
                raise ValueError(f"action of {name} is not numeric: {value!r}") from error
            if array.shape != (2,):
                raise ValueError(f"action of {name} must have shape (2,), got {array.shape}")
            if not np.isfinite(array).all():
                raise ValueError(f"action of {name} is not finite: {array.tolist()}")
            out[index] = array
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing action for live agent(s) {missing}")
        return out

    def state(self) -> np.ndarray:
        return self.core.state()[0].numpy()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        from flockzoo.render import HumanViewer, render_frame

        frame = render_frame(
            self.scenario,
            self.poses,
            self.config.robot_radius,
            lidar=self.core.world.lidar()[0].numpy() if self.config.render_beams else None,
        )
        if self.render_mode == "rgb_array":
            return frame
        if self._viewer is None:
            self._viewer = HumanViewer()
        self._viewer.show(frame)
        return None

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    def __getstate__(self) -> dict[str, Any]:
        # a copy or pickle opens its own window on its first human render (a matplotlib
        # figure cannot be pickled, and two envs must not draw into one)
        state = self.__dict__.copy()
        state["_viewer"] = None
        return state

    # --- flockzoo extras --------------------------------------------------------------------
    @property
    def poses(self) -> np.ndarray:
        """(n, 3) float64 array of x [m], y [m], theta [rad]."""
        return self.core.world.poses[0].numpy().astype(np.float64)

    @property
    def scenario(self) -> Scenario:
        return self.core.scenario

    @property
    def config(self) -> FlockConfig:
        """Every setting of this env (frozen)."""
        return self.core.config
