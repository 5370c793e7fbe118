"""PettingZoo adapter: a B = 1 view of
[`flockzoo.batched.BatchedFlock`][flockzoo.batched.BatchedFlock].

The env card (arguments, observation, action, reward, episode end, state, infos,
version history) is the docstring of [`flockzoo.flock_v1`][flockzoo.flock_v1] (and of
[`flockzoo.flock_v0`][flockzoo.flock_v0] for the first version), the versioned modules users
import (`flock_v1.parallel_env`, `flock_v1.env`, `flock_v1.raw_env`); this module holds the
classes behind them.
"""

from __future__ import annotations

import os
import warnings
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from flockzoo.batched import BatchedFlock, action_values
from flockzoo.config import FlockConfig, check_seed
from flockzoo.geometry import Scenario

if TYPE_CHECKING:  # imported on the first human render only (as in render())
    from flockzoo.render import HumanViewer

AgentID = str

_REAL_KINDS = frozenset("fiu")
"""numpy dtype kinds of real numbers (float, signed and unsigned int); bool is kind "b"."""


class FlockParallelEnv(ParallelEnv):
    """Flocking robots as a PettingZoo `ParallelEnv` (module docstring is the env card)."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "flock_v0",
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
            num_envs=1,
            n_agents=n_agents,
            scenario=scenario,
            max_cycles=max_cycles,
            cold_start=True,  # a cold cache steps on torch while numba compiles (batched.py)
            **options,
        )
        # the versioned module's name (PettingZoo's metadata["name"]), per instance
        self.metadata = {  # type: ignore[misc]  # PettingZoo reads it from the instance
            **self.metadata,
            "name": f"flock_v{self.core.config.version}",
        }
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
        self._viewer: HumanViewer | None = None

    # --- PettingZoo API ---------------------------------------------------------------------
    def observation_space(self, agent: AgentID) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: AgentID) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[AgentID, np.ndarray], dict[AgentID, dict]]:
        """Start an episode; `seed` None or an int >= 0.

        `options` (None or a dict; keys in `RESET_OPTIONS`): `"scenario_seed"` (an int
        >= 0) starts the episode on that map of a seeded scenario (`obstacles`, the
        `procedural` family), the same episode as an env built with that `scenario_seed`
        and reset with the same `seed`; the env stays on that map until the next map
        change. Unknown keys warn (see `check_reset_options`).

        Raises:
            TypeError, ValueError: `seed` is not None or an int >= 0; `options` is not a
                dict, or an option's value is invalid (the message names the key); the
                scenario is not seeded.
        """
        scenario_seed = check_reset_options(options).get("scenario_seed")
        obs = self.core.reset(seed=seed, scenario_seed=scenario_seed)[0].numpy()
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
        action = self._action_array(actions)  # every check happens here
        core = self.core
        if core.world.backend == "numba":
            # fast path: numpy in and out, output buffers reused (BatchedFlock._step_arrays)
            obs_b, reward_b, table_b, terminated_b, truncated_b = core._step_arrays(action[None])
            obs = obs_b[0]
            reward = reward_b[0].tolist()
            table = table_b[0].tolist()
            terminated = bool(terminated_b[0])
            truncated = bool(truncated_b[0])
        else:
            result = core.step(torch.from_numpy(action).unsqueeze(0))
            obs = result.obs[0].numpy()
            reward = result.reward[0].tolist()
            table = result.info_table[0].tolist()
            terminated = bool(result.terminated[0])
            truncated = bool(result.truncated[0])
        agents = self.agents  # every robot is live until the episode ends for all
        observations = dict(zip(agents, obs, strict=True))
        rewards = dict(zip(agents, reward, strict=True))
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        info = dict(zip(core.info_keys, table, strict=True))
        infos = {a: info.copy() for a in agents}  # one dict per agent: callers may mutate theirs
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _action_array(self, actions: dict[AgentID, Any]) -> np.ndarray:
        """Validate the action dict before anything changes; (n, 2) float32.

        The common case (every live agent present, each action a real-valued numpy array)
        costs one dtype look-up per agent and one conversion; anything else (lists, tensors,
        missing or unknown agents, bad values) takes the per-agent path that names the
        offending agent.
        """
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict of agent name -> action, got {type(actions)}")
        if len(actions) == len(self.possible_agents) and actions.keys() == self._index.keys():
            values = [actions[a] for a in self.possible_agents]
            try:
                kinds = {v.dtype.kind for v in values}  # numpy only: torch dtypes have no kind
            except AttributeError:
                kinds = None
            if kinds is not None and kinds <= _REAL_KINDS:
                try:
                    out = np.asarray(values, dtype=np.float32)
                except ValueError:  # ragged shapes
                    out = None
                if out is not None and out.shape == (len(values), 2) and np.isfinite(out).all():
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
            out[index] = check_action(name, value)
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
            field=self.core.field if self.config.render_field else None,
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

    @property
    def backend(self) -> str:
        """The simulation backend this env steps on, `"numba"` or `"torch"`. `"auto"` on a
        cold numba cache starts on torch and moves to numba at the first reset after the
        background warm-up filled the cache (`flockzoo.sim._warm`)."""
        return self.core.world.backend


RESET_OPTIONS: tuple[str, ...] = ("scenario_seed",)
"""Keys `reset(options=...)` understands. `"scenario_seed"`: an int >= 0, the map of a
seeded scenario the episode starts on. Everything else about an episode (scenario,
population, config) is fixed at construction; `FlockConfig.map_seeds` draws a fresh map per
episode without options."""


def check_reset_options(options: Any) -> dict[str, Any]:
    """Check `reset(options=...)`: None or a dict; return the known options, checked.

    Unknown keys warn rather than raise because PettingZoo's own conformance tests
    (`api_test`, `parallel_api_test`) call `reset(options={"options": 1})` and require
    an env to accept it; a warning still tells a user that the option does nothing. A known
    key with a bad value raises.

    Raises:
        TypeError: `options` is neither None nor a dict; `scenario_seed` is not an int.
        ValueError: `scenario_seed` is negative.
    """
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise TypeError(f"reset options must be None or a dict, got {type(options).__name__}")
    unknown = sorted(map(repr, set(options) - set(RESET_OPTIONS)))
    if unknown:
        warnings.warn(
            f"reset option(s) {', '.join(unknown)} ignored: flock_v0 understands "
            f"{', '.join(map(repr, RESET_OPTIONS))}; pass other settings (scenario, "
            "FlockConfig fields) when creating the env",
            UserWarning,
            stacklevel=3,
        )
    known = {}
    if "scenario_seed" in options:
        name = "reset option 'scenario_seed'"
        value = options["scenario_seed"]
        if value is None:
            raise TypeError(f"{name} must be an int >= 0, got None")
        known["scenario_seed"] = check_seed(value, name)
    return known


def check_action(name: AgentID, value: Any) -> np.ndarray:
    """One agent's action as a (2,) float32 array, or a `ValueError` naming the agent.

    Accepted: real numbers (ints or floats) as a numpy array, list, tuple or tensor of shape
    (2,), finite. Refused: strings, bools, complex or object data, tensors that track
    gradients (call `.detach()`; an env step is not differentiable), NaN and inf.
    """
    if isinstance(value, torch.Tensor):
        if value.requires_grad:
            raise ValueError(
                f"action of {name} is a tensor that requires grad; pass tensor.detach() "
                "(env steps are not differentiable)"
            )
        try:
            value = action_values(value).cpu().numpy()
        except TypeError as error:
            raise ValueError(f"{str(error).replace('action', f'action of {name}', 1)}") from None
    elif isinstance(value, str | bytes):
        raise ValueError(f"action of {name} is not numeric: {value!r}")
    elif isinstance(value, list | tuple) and any(
        isinstance(x, bool | np.bool_ | str | bytes) for x in value
    ):
        raise ValueError(f"action of {name} must hold real numbers, got {value!r}")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"action of {name} is not numeric: {value!r}") from error
    if array.dtype.kind not in _REAL_KINDS:
        raise ValueError(
            f"action of {name} is not numeric: {value!r} (dtype {array.dtype}); actions are "
            "real numbers in [-1, 1]"
        )
    if array.shape != (2,):
        raise ValueError(f"action of {name} must have shape (2,), got {array.shape}")
    array = array.astype(np.float32)
    if not np.isfinite(array).all():
        raise ValueError(f"action of {name} is not finite: {array.tolist()}")
    return array


class FlockAECEnv(parallel_to_aec_wrapper):
    """The AEC view of [`FlockParallelEnv`][flockzoo.envs.pettingzoo.FlockParallelEnv] (what
    `raw_env` of [`flockzoo.flock_v1`][flockzoo.flock_v1] and `flockzoo.flock_v0` returns; their
    `env` wraps it).

    PettingZoo's converter buffers each agent's action and hands the batch to the parallel env
    after the last agent, so a bad action would only fail there, blamed on a later agent, and
    stay buffered. This subclass checks every action at its own agent's step, with the same
    rule as the parallel env ([`check_action`][flockzoo.envs.pettingzoo.check_action]), before
    buffering it; a refused action leaves the env as it was, and the same agent can step again.
    """

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if action is not None or not (self.terminations[agent] or self.truncations[agent]):
            action = check_action(agent, action)
        super().step(action)
