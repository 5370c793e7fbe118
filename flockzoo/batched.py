"""The batched flocking core: B worlds x n robots, stepped as tensors.

This is the one implementation of the flocking task. The PettingZoo env is a B = 1 view of it
and the TorchRL env wraps it as is, so both see the same physics, observation and reward.

Shapes (B = `num_envs`, n = `n_agents`, D = `obs_dim`, k = state grid side):

* `reset()` -> observations (B, n, D) float32
* `step(action (B, n, 2))` -> [`FlockStep`][flockzoo.batched.FlockStep] with obs (B, n, D), reward
  (B, n), terminated (B,) bool, truncated (B,) bool and `info`: a dict of (B,) float tensors
  ([`INFO_KEYS`][flockzoo.batched.INFO_KEYS])
* `state()` -> (B, k, k, 3 or 4) float32 (see
  [`flockzoo.task.state_grid`][flockzoo.task.state_grid])

Worlds are not reset automatically: call `reset(mask=done)` for the finished ones (that is
what TorchRL's partial resets do).

Every world runs on one map (the scenario's walls, obstacles, path, spawn region and goal).
`set_scenario` and `reset(scenario_seed=k)` swap it, and with `FlockConfig.map_seeds` set to
`"train"` or `"held_out"` every reset of all worlds draws a fresh map seed; the observation,
action and state shapes do not depend on the map.

Building a map and stepping on it are apart: `flockzoo.sim.build` turns a scenario source,
its seed, the population and the config into an immutable map (the built scenario, walls,
path, navigation field and the compiled kernels' parameters), and this module only adopts it
(`BatchedFlock.map`) and steps the worlds on it; the builder never calls back here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, NamedTuple, cast

import numpy as np
import torch

from flockzoo import metrics, scenarios, task
from flockzoo.config import FlockConfig, check_seed
from flockzoo.geometry import Scenario
from flockzoo.geometry.field import NavigationField
from flockzoo.scenarios.procedural import EVAL_SEED_START
from flockzoo.sim import _field_task_kernels, _step_kernel, _task_kernels, _warm
from flockzoo.sim._copies import pack, unpack
from flockzoo.sim._dynamics_kernels import new_state as new_world_state
from flockzoo.sim.build import BuiltMap, ScenarioSource, build_map, describe
from flockzoo.sim.field import sample_torch
from flockzoo.sim.lidar import GRID_MIN_ROBOTS, GRID_OCCUPANCY, beam_table, scans_in_parallel
from flockzoo.sim.path import PathGeometry
from flockzoo.sim.world import World

INFO_KEYS = (
    "alignment",
    "polarization",
    "cohesion",
    "group_area",
    "min_distance",
    "robot_collisions",
    "wall_collisions",
    "progress",
    "distance_travelled",
    "goal_reached",
    "time",
)
"""Per-world metrics of every step (docs/environment.md). `robot_collisions` / `wall_collisions`
count robots in contact in that step; `progress` is the flock centroid's arc length along the
path over the path length; `distance_travelled` the mean distance per robot since reset [m];
`time` the simulated time since reset [s]; `goal_reached` 1.0 once the centroid is in the
goal region."""


INFO_KEYS_V1 = (
    *INFO_KEYS,
    "arrived_fraction",
    "contact_events",
    "distance_to_goal",
    "time_bound",
)
"""Per-world metrics of every flock_v1 step: [`INFO_KEYS`][flockzoo.batched.INFO_KEYS] and
`arrived_fraction` (robots inside the goal region / n), `contact_events` (robots whose
contact, with a robot, wall or obstacle, started this step), `distance_to_goal` (mean
navigation-field distance D of the robots [m]) and `time_bound` (D(spawn centroid) / v_max,
the episode's physical time bound [s]). In flock_v1 `progress` is 1 - mean D / its value at
reset and `goal_reached` is 1.0 once `FlockConfig.success_fraction` of the robots were inside
the goal region at once."""


_STATE_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _state_dtype(dtype: torch.dtype | str) -> torch.dtype:
    """The state's precision from a torch dtype or its name (checked: the kernels take only
    these two)."""
    chosen = _STATE_DTYPES.get(dtype.removeprefix("torch.")) if isinstance(dtype, str) else dtype
    if chosen is None or chosen not in _STATE_DTYPES.values():
        raise ValueError(
            f"dtype must be torch.float32 or torch.float64 (or 'float32' / 'float64'), "
            f"got {dtype!r}"
        )
    return chosen


class FlockStep(NamedTuple):
    """What one batched step returns (module docstring for shapes).

    `info_table` (B, len(INFO_KEYS)) holds the metrics as columns (B, len(INFO_KEYS_V1)) in
    flock_v1); `info` is the same as a dict of (B,) views, one per key.
    """

    obs: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    info_table: torch.Tensor

    @property
    def info(self) -> dict[str, torch.Tensor]:
        keys = INFO_KEYS_V1 if self.info_table.shape[1] == len(INFO_KEYS_V1) else INFO_KEYS
        return dict(zip(keys, self.info_table.unbind(1), strict=True))


class _CompiledViews(NamedTuple):
    """numpy views of the core's persistent tensors that the compiled task step updates in
    place (numba backend): steps (B,), travelled (B, n), goal_reached (B,), centroid_arc (B,),
    and the path's segments, tangent, seg_length, start_length; flock_v1's field_distance
    (B, n), in_contact (B, n), start_distance (B,) and time_bound (B,) (empty in flock_v0)."""

    steps: np.ndarray
    travelled: np.ndarray
    goal_reached: np.ndarray
    centroid_arc: np.ndarray
    path_arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    field_state: tuple[np.ndarray, ...]


class BatchedFlock:
    """`num_envs` flocking worlds of `n_agents` TurtleBot3-like robots on one scenario.

    Args:
        num_envs: number of worlds B stepped together.
        n_agents: robots per world n.
        scenario: a registered name (`flockzoo.scenarios.names()`), a GeoJSON file path or a
            [`Scenario`][flockzoo.geometry.Scenario].
        max_cycles: steps before truncation (overrides `config.max_cycles`).
        seed: seed of the first reset when `reset` is called without one.
        scenario_seed: seed of a seeded scenario's map (`obstacles`, the `procedural`
            family; `scenarios.is_seeded`). Every world shares the map; `reset(...,
            scenario_seed=k)` and `set_scenario` swap it, and `FlockConfig.map_seeds` draws
            a fresh one at every full reset.
        device: where the state lives.
        dtype: the precision of the state: `torch.float32` or `torch.float64` (or their
            names, "float32" / "float64", as env options from the command line give them).
        backend: `"auto"`, `"numba"` or `"torch"` (see `flockzoo.sim.world`); on the CPU
            `"auto"` is numba. `world.backend` says which one runs.
        config: a [`FlockConfig`][flockzoo.config.FlockConfig]; `**options` override its fields by
            name.
        cold_start: with `"auto"`, one world and numba's cache cold, step on torch (it compiles
            nothing) until the first reset after a background warm-up filled the cache
            (`flockzoo.sim._warm`). The PettingZoo env asks for it: a short script or CI job
            that builds one then starts in seconds. flockzoo's own long jobs (training,
            evaluation, the benchmark) do not: they compile in the foreground once per
            machine, so that a seed gives the same episodes whatever the cache holds.

    The current map is `map`, a `flockzoo.sim.build.BuiltMap` (read-only; `set_scenario`
    replaces it); `scenario`, `scenario_source`, `scenario_seed`, `path`, `field` and
    `goal_radius` read it.
    """

    _torch_until_warm = False
    """Whether `"auto"` chose torch because numba's cache was cold: `_numba_once_warm` then
    moves the worlds to numba at a reset of all of them (False in pickles made before it)."""

    def __init__(
        self,
        num_envs: int = 1,
        n_agents: int = 9,
        scenario: str | os.PathLike[str] | Scenario = "open",
        max_cycles: int | None = None,
        *,
        seed: int | None = None,
        scenario_seed: int = 0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype | str = torch.float32,
        backend: str = "auto",
        config: FlockConfig | None = None,
        cold_start: bool = False,
        **options: Any,
    ) -> None:
        dtype = _state_dtype(dtype)
        if not isinstance(n_agents, int) or n_agents < 1:
            raise ValueError(f"n_agents must be a positive int, got {n_agents!r}")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if max_cycles is not None:
            options["max_cycles"] = max_cycles
        self.config = FlockConfig.from_options(options, base=config)
        self.num_envs = num_envs
        self.n_agents = n_agents
        self.device = torch.device(device)
        # with cold_start, "auto" for one world on a cold numba cache: the compile-free torch
        # step until the background warm-up is done (flockzoo.sim._warm, _numba_once_warm)
        if cold_start:
            chosen = _warm.auto_backend(backend, self.device, self.config.version, dtype, num_envs)
            self._torch_until_warm = backend == "auto" and chosen == "torch"
            backend = chosen
        self.world = World(
            np.zeros((0, 4)),
            num_envs,
            n_agents,
            self.config,
            device=self.device,
            dtype=dtype,
            backend=backend,
        )
        self.layout = task.ObservationLayout.from_config(self.config)
        self.obs_dim = self.layout.size
        k = task.grid_size(n_agents)
        self.state_shape = (k, k, 4 if self.config.state_occupancy else 3)
        self._default_seed = check_seed(seed)
        self._np_rng: np.random.Generator | None = None
        self._map_rng: np.random.Generator | None = None
        self._generator = torch.Generator(device=self.device)
        self.steps = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.travelled = torch.zeros((num_envs, n_agents), dtype=dtype, device=self.device)
        self.goal_reached = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        # the flock centroid's arc length along the path after the last step (progress reward)
        self.centroid_arc = torch.zeros(num_envs, dtype=dtype, device=self.device)
        # flock_v1: each robot's field distance D after the last step, whether it was in
        # contact, the flock's mean D at reset and the episode's time bound
        shape = (num_envs, n_agents)
        self.field_distance = torch.zeros(shape, dtype=dtype, device=self.device)
        self.in_contact = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self.start_distance = torch.zeros(num_envs, dtype=dtype, device=self.device)
        self.time_bound = torch.zeros(num_envs, dtype=dtype, device=self.device)
        self.info_keys = INFO_KEYS_V1 if self.config.version == 1 else INFO_KEYS
        self._obs: torch.Tensor | None = None
        self._fast_buffers: tuple | None = None  # _step_arrays' outputs, made on first use
        self.set_scenario(scenario, scenario_seed)
        self._stale_poses = False  # (a first reset may leave worlds out, as it always could)

    def _project(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`PathGeometry.project` on the world's backend: a torch world never calls a compiled
        kernel, so a process with an empty numba cache runs it without compiling
        (docs/performance.md, "Cold start")."""
        return self.path.project(points, self.world.backend)

    # ------------------------------------------------------------------------------------------
    def set_scenario(self, scenario: ScenarioSource, scenario_seed: int = 0) -> None:
        """Put every world on another map: walls, obstacles, path, spawn region and goal.

        The observation, action and state shapes stay the same; the robots' poses do not fit
        the new map, so call `reset` (of all worlds) before the next `step`.

        Args:
            scenario: a registered name, a GeoJSON/WKT file path or a
                [`Scenario`][flockzoo.geometry.Scenario], validated for this population.
            scenario_seed: the map seed of a seeded scenario (ignored by the others).

        Raises:
            TypeError, ValueError: `scenario_seed` is not an int >= 0; the scenario is
                unknown or invalid for this population; `FlockConfig.map_seeds` draws maps
                but the scenario is not seeded.
        """
        self._adopt(
            build_map(
                scenario, scenario_seed, self.n_agents, self.config, self.device, self.world.dtype
            )
        )

    def _adopt(self, built: BuiltMap) -> None:
        """Put every world on the map `built` (the worlds' poses then need a full reset)."""
        self.map = built
        self.world.set_segments(built.segments)
        self._compiled_views = self._make_compiled_views()
        self._obs = None  # the poses belong to the old map: reset every world before stepping
        self._stale_poses = True

    @property
    def scenario(self) -> Scenario:
        """The current map's [`Scenario`][flockzoo.geometry.Scenario], built for this
        population."""
        return self.map.scenario

    @property
    def scenario_source(self) -> ScenarioSource:
        """What the current map was built from (name, path or object; `reset(scenario_seed=k)`
        rebuilds it with another seed)."""
        return self.map.source

    @property
    def scenario_seed(self) -> int | None:
        """The current map's seed (None for a scenario that is not seeded)."""
        return self.map.seed

    @property
    def path(self) -> PathGeometry:
        """The current map's path (nearest-point queries on the core's device and dtype)."""
        return self.map.path

    @property
    def field(self) -> NavigationField | None:
        """The current map's navigation field (flock_v1; None in flock_v0)."""
        return self.map.field

    @property
    def goal_radius(self) -> float:
        """[m] Radius of the goal region of the current map (flock_v1 may have grown a built-in
        map's, `flockzoo.scenarios.goal`)."""
        return self.map.goal_radius

    def _make_compiled_views(self) -> _CompiledViews | None:
        """numpy views of the persistent tensors (all updated in place) for the task kernel
        (numba backend only; None otherwise)."""
        if self.world.backend != "numba":
            return None
        return _CompiledViews(
            self.steps.numpy(),
            self.travelled.numpy(),
            self.goal_reached.numpy(),
            self.centroid_arc.numpy(),
            self.map.path_arrays(),
            (
                self.field_distance.numpy(),
                self.in_contact.numpy(),
                self.start_distance.numpy(),
                self.time_bound.numpy(),
            )
            if self.config.version == 1
            else (),
        )

    def _numba_views(self) -> _CompiledViews:
        views = self._compiled_views
        if views is None:
            raise RuntimeError(
                f"the compiled task step needs the numba backend, not {self.world.backend!r}"
            )
        return views

    def _numba_once_warm(self) -> None:
        """Move worlds that `"auto"` started on torch, numba's cache being cold, to the compiled
        kernels once the background warm-up has filled the cache (`flockzoo.sim._warm`).
        Called at a reset of every world, so that each episode runs on one backend."""
        version, dtype = self.config.version, _warm.dtype_name(self.world.dtype)
        if not _warm.is_warm(version, dtype):
            return
        self._torch_until_warm = False
        world = self.world
        for name in ("pos", "theta", "v", "omega", "robot_contact", "wall_contact"):
            setattr(world, name, getattr(world, name).contiguous())  # the kernels' layout
        world.backend = "numba"
        world._arrays = None
        self._compiled_views = self._make_compiled_views()
        self._fast_buffers = None

    # copies and pickles: tensors and the generator go by value (flockzoo/sim/_copies.py), and
    # the numpy views are dropped and rebuilt on the new tensors: a view copied or unpickled
    # beside its tensor becomes a separate array (the kernel would advance the copy's views
    # while torch reads its tensors: episodes that never truncate)
    def __getstate__(self) -> dict[str, Any]:
        state = pack(self.__dict__)
        state["_compiled_views"] = None
        state["_fast_buffers"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(unpack(state))
        self._compiled_views = self._make_compiled_views()
        self._fast_buffers = None

    # ------------------------------------------------------------------------------------------
    def seed(self, seed: int | None) -> None:
        """Re-seed the spawn and dynamics generators (None: fresh OS entropy).

        Raises:
            TypeError, ValueError: `seed` is not None or an int >= 0.
        """
        sequence = np.random.SeedSequence(check_seed(seed))
        # a third child for the map draws: the first two (and so every spawn layout and
        # contact draw of a given seed) are the same as before it existed
        spawn_seq, torch_seq, map_seq = sequence.spawn(3)
        self._np_rng = np.random.default_rng(spawn_seq)
        self._generator.manual_seed(int(torch_seq.generate_state(1, dtype=np.uint64)[0] >> 1))
        self._map_rng = np.random.default_rng(map_seq)

    def _spawn_rng(self) -> np.random.Generator:
        """The spawn generator, seeded with the default seed on first use."""
        if self._np_rng is None:
            self.seed(self._default_seed)
        return cast(np.random.Generator, self._np_rng)  # seed() has just set it

    def _map_gen(self) -> np.random.Generator:
        """The map-seed generator (of `FlockConfig.map_seeds`), seeded as `_spawn_rng`."""
        self._spawn_rng()
        return cast(np.random.Generator, self._map_rng)  # seed() sets both

    def rng_state(self) -> dict[str, Any]:
        """The spawn, dynamics and map generators' states (for exact resume of training)."""
        return {
            "numpy": self._spawn_rng().bit_generator.state,
            "torch": self._generator.get_state(),
            "map": self._map_gen().bit_generator.state,
        }

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Restore what [`rng_state`][flockzoo.batched.BatchedFlock.rng_state] returned (a state
        saved before the map generator existed leaves it as it is)."""
        self._spawn_rng().bit_generator.state = state["numpy"]
        self._generator.set_state(state["torch"])
        if "map" in state:
            self._map_gen().bit_generator.state = state["map"]

    def reset(
        self,
        seed: int | None = None,
        mask: torch.Tensor | None = None,
        scenario_seed: int | None = None,
    ) -> torch.Tensor:
        """Re-spawn all worlds (or those where `mask` (B,) is True); return (B, n, D) obs.

        Args:
            seed: re-seeds the spawn, dynamics and map generators first (None: go on with
                them; the constructor's `seed` on the first reset).
            mask: (B,) bool, the worlds to reset (None: all).
            scenario_seed: put every world on the map of this seed of the (seeded) scenario
                first, as `set_scenario(scenario, scenario_seed)` would; the episode is then
                the one an env built with `scenario_seed` would start with the same `seed`.
                Without it, a reset of all worlds with `FlockConfig.map_seeds` "train" or
                "held_out" draws the map seed from the map generator.

        Raises:
            TypeError, ValueError: `seed` or `scenario_seed` is not None or an int >= 0;
                `mask` has the wrong shape or is not boolean; `scenario_seed` is given for
                a scenario that is not seeded, or with a mask that leaves worlds out.
        """
        seed = check_seed(seed)
        scenario_seed = check_seed(scenario_seed, "scenario_seed")
        if seed is not None or self._np_rng is None:
            self.seed(seed if seed is not None else self._default_seed)
        rng = self._spawn_rng()
        if mask is None:
            worlds = torch.arange(self.num_envs, device=self.device)
        else:
            mask = torch.as_tensor(mask, device=self.device)
            if mask.dtype != torch.bool:
                raise TypeError(f"reset mask must be a bool tensor, got dtype {mask.dtype}")
            mask = mask.reshape(-1)
            if mask.shape != (self.num_envs,):
                raise ValueError(
                    f"reset mask must have shape ({self.num_envs},), got {tuple(mask.shape)}"
                )
            worlds = mask.nonzero().flatten()
        every_world = len(worlds) == self.num_envs
        if every_world and self._torch_until_warm:
            self._numba_once_warm()
        if scenario_seed is not None:
            if not scenarios.is_seeded(self.scenario_source):
                raise ValueError(
                    f"scenario_seed={scenario_seed} given, but scenario "
                    f"{describe(self.scenario_source)} is not seeded: no seed changes its map"
                )
            if not every_world:
                raise ValueError(
                    "scenario_seed needs a reset of every world (the worlds share one map); "
                    f"the mask resets {len(worlds)} of {self.num_envs}"
                )
            self._switch_map(scenario_seed)
        elif every_world and self.config.map_seeds != "fixed":
            self._draw_map()
        if self._stale_poses and not every_world:
            raise RuntimeError(
                "the map changed (set_scenario): reset every world before a partial reset"
            )
        self._stale_poses = False
        if len(worlds):
            poses = np.stack(
                [
                    scenarios.spawn_poses(
                        self.scenario, self.n_agents, self.config.robot_radius, rng
                    )
                    for _ in range(len(worlds))
                ]
            )
            self.world.set_poses(torch.as_tensor(poses), worlds)
            self.world.v[worlds] = 0.0
            self.steps[worlds] = 0
            self.travelled[worlds] = 0.0
            self.goal_reached[worlds] = False
            _, arc = self._project(self.world.pos[worlds].mean(1))
            self.centroid_arc[worlds] = arc
            if self.config.version == 1:
                pos = self.world.pos[worlds]
                distance, _ = self.sample_field(pos)
                self.field_distance[worlds] = distance
                self.in_contact[worlds] = False
                self.start_distance[worlds] = distance.mean(-1)
                centre, _ = self.sample_field(pos.mean(1, keepdim=True))
                self.time_bound[worlds] = centre[:, 0] / self.config.max_linear_speed
        world = self.world
        path_angle, arc = self._project(world.pos)
        if self.config.version == 1:
            _, field_angle = self.sample_field(world.pos)
            lidar = task.sensor_noise(world.lidar(), self.config, self._generator)
            self._obs = self._observe(lidar, field_angle, arc, path_angle)
            return self._obs
        lidar = task.sensor_noise(world.lidar(), self.config, self._generator)
        self._obs = self._observe(lidar, path_angle, arc)
        return self._obs

    def sample_field(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The navigation field at `points` (..., 2) [m] (flock_v1): (D (...) [m], the
        direction phi of the shortest route (...) [rad]), in the points' dtype.

        Raises:
            RuntimeError: the core runs flock_v0, which has no field.
        """
        built = self.map
        if not built.field_tensors:
            raise RuntimeError("flock_v0 has no navigation field (FlockConfig.version is 0)")
        distance_t, dir_x_t, dir_y_t = built.field_tensors
        flat = points.reshape(1, -1, 2).to(torch.float64)
        distance, angle = sample_torch(distance_t, dir_x_t, dir_y_t, built.field_arrays[3], flat)
        shape = points.shape[:-1]
        return distance.reshape(shape).to(points.dtype), angle.reshape(shape).to(points.dtype)

    def _observe(
        self,
        lidar: torch.Tensor,
        reference: torch.Tensor,
        arc: torch.Tensor,
        path_angle: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(B, n, D) observations of the worlds as they are now (torch), from the ranges after
        any noise, each robot's reference direction (flock_v0: the path tangent, flock_v1:
        the field's phi; (B, n)) and its nearest path point's arc (B, n) and tangent
        (`path_angle`, when the reference is not the tangent) for the lookahead values."""
        world = self.world
        ahead = None
        if self.config.path_lookahead > 0:
            tangent = reference if path_angle is None else path_angle
            ahead = task.lookahead_error(
                self.path,
                world.pos,
                world.theta,
                tangent,
                arc,
                self.config.path_lookahead,
                None if path_angle is None else reference,  # flock_v1: phi at the goal
            )
        heading = task.heading_error(world.theta, reference)
        return task.observe(lidar, world.v, world.omega, heading, self.config, ahead)

    def _switch_map(self, scenario_seed: int) -> None:
        """The map of `scenario_seed` of the current scenario (built only if it differs)."""
        if scenario_seed != self.scenario_seed:
            self.set_scenario(self.scenario_source, scenario_seed)

    def _draw_map(self) -> None:
        """Switch to the next map seed of `FlockConfig.map_seeds`: below `EVAL_SEED_START`
        for "train", from it upwards for "held_out". A seed whose map cannot hold this
        population (`scenarios.make` refuses it) is passed over for the next draw."""
        if self.config.map_seeds == "train":
            low, high = 0, EVAL_SEED_START
        else:
            low, high = EVAL_SEED_START, 2**32
        error: ValueError | None = None
        for _ in range(_MAP_DRAWS):
            try:
                self._switch_map(int(self._map_gen().integers(low, high)))
            except ValueError as failure:  # set_scenario changes nothing before it succeeds
                error = failure
                continue
            return
        raise ValueError(
            f"FlockConfig.map_seeds={self.config.map_seeds!r}: no valid map of scenario "
            f"{describe(self.scenario_source)} for {self.n_agents} robots in {_MAP_DRAWS} "
            f"draws; last reason: {error}"
        )

    def step(self, action: torch.Tensor) -> FlockStep:
        """Advance all worlds one step with actions (B, n, 2) in [-1, 1] (clipped)."""
        action = _action_tensor(action, self.device)
        expected = (self.num_envs, self.n_agents, 2)
        if tuple(action.shape) != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(action.shape)}")
        action = action.to(self.world.dtype)
        finite = np.isfinite(action.numpy()) if action.device.type == "cpu" else None
        if not (finite.all() if finite is not None else bool(torch.isfinite(action).all())):
            bad = (~torch.isfinite(action)).any(-1).nonzero()[0].tolist()
            raise ValueError(f"action of world {bad[0]}, robot {bad[1]} is not finite (NaN or inf)")
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        action = action.clamp(-1.0, 1.0)
        u = torch.rand(
            (self.num_envs, self.n_agents),
            generator=self._generator,
            device=self.device,
            dtype=self.world.dtype,
        )
        world = self.world
        prev = world.pos
        world.step(self._body_frame(action), u)
        self.steps += 1
        lidar = task.sensor_noise(world.lidar(), self.config, self._generator)
        if world.backend == "numba":
            return self._finish_compiled(prev, lidar, action)
        if self.config.version == 1:
            return self._finish_torch_v1(prev, lidar, action)
        return self._finish_torch(prev, lidar, action)

    def _body_frame(self, action: torch.Tensor) -> torch.Tensor:
        """(B, n, 2) actions in the robots' body frames, as the controller takes them.

        With `action_frame="world"` the world-frame vector a is turned by -theta:
        (cos t a_x + sin t a_y, -sin t a_x + cos t a_y). Its components may then exceed 1 by
        up to sqrt(2); the controller clips the speed it drives to v_max either way."""
        if self.config.action_frame == "body":
            return action
        cos, sin = torch.cos(self.world.theta), torch.sin(self.world.theta)
        ax, ay = action[..., 0], action[..., 1]
        return torch.stack((cos * ax + sin * ay, cos * ay - sin * ax), dim=-1)

    def _finish_torch(
        self, prev: torch.Tensor, lidar: torch.Tensor, action: torch.Tensor
    ) -> FlockStep:
        """Task step in torch (any device): the definition the compiled path must match."""
        world = self.world
        self.travelled += (world.pos - prev).norm(dim=-1)
        # one path query for every robot and, as point n, the flock centroid
        centroid = world.pos.mean(1, keepdim=True)  # (B, 1, 2)
        angles, arcs = self._project(torch.cat((world.pos, centroid), dim=1))
        path_angle = angles[:, :-1]
        self._obs = self._observe(lidar, path_angle, arcs[:, :-1])
        aligned = torch.cos(world.theta - path_angle)  # (B, n)
        speed = task.speed_along_path(world.v, aligned, self.config.max_linear_speed)
        rew = task.reward(aligned, action, speed, self.config)
        if self.config.reward_progress:
            gain = (arcs[:, -1] - self.centroid_arc) / (
                self.config.max_linear_speed * self.config.dt
            )
            rew = rew + self.config.reward_progress * gain.unsqueeze(-1)
        if self.config.reward_contact:
            touching = (world.robot_contact | world.wall_contact).to(rew.dtype)  # (B, n)
            if not self.config.per_agent_reward:
                touching = touching.mean(-1, keepdim=True)
            rew = rew - self.config.reward_contact * touching
        self.centroid_arc.copy_(arcs[:, -1])

        at_goal = (centroid[:, 0] - self.path.goal).norm(dim=-1) <= self.map.goal_radius
        self.goal_reached |= at_goal
        if self.config.reward_goal:
            rew = rew + task.goal_bonus(at_goal, self.steps, self.config).to(rew).unsqueeze(-1)
        terminated = at_goal
        truncated = (self.steps >= self.config.max_cycles) & ~terminated

        table = self._info_table(path_angle, arcs[:, -1])
        return FlockStep(self._obs, rew, terminated, truncated, table)

    def _finish_torch_v1(
        self, prev: torch.Tensor, lidar: torch.Tensor, action: torch.Tensor
    ) -> FlockStep:
        """flock_v1's task step in torch (any device): the definition the compiled path
        (`flockzoo.sim._field_task_kernels`) must match."""
        world = self.world
        config = self.config
        self.travelled += (world.pos - prev).norm(dim=-1)
        distance, field_angle = self.sample_field(world.pos)
        arc = path_angle = None
        if config.path_lookahead > 0:
            path_angle, arc = self._project(world.pos)
        self._obs = self._observe(lidar, field_angle, cast(torch.Tensor, arc), path_angle)
        aligned = torch.cos(world.theta - field_angle)  # (B, n)
        progress = task.field_progress(self.field_distance, distance, config)
        contact = world.robot_contact | world.wall_contact
        events = contact & ~self.in_contact
        rew = task.reward_v1(aligned, action, progress, events, config)
        self.field_distance.copy_(distance)
        self.in_contact.copy_(contact)
        inside = (world.pos - self.path.goal).norm(dim=-1) <= self.map.goal_radius  # (B, n)
        arrived = inside.sum(-1) >= task.robots_needed(self.n_agents, config.success_fraction)
        self.goal_reached |= arrived
        terminated = arrived
        truncated = (self.steps >= config.max_cycles) & ~terminated
        table = self._info_table_v1(field_angle, distance, inside, events)
        return FlockStep(self._obs, rew, terminated, truncated, table)

    def _info_table_v1(
        self,
        field_angle: torch.Tensor,
        distance: torch.Tensor,
        inside: torch.Tensor,
        events: torch.Tensor,
    ) -> torch.Tensor:
        """(B, len(INFO_KEYS_V1)) flock_v1 metrics from the robots' field directions and
        distances (B, n), whether each is in the goal region and whether its contact started
        this step (B, n) bool: the torch definition."""
        world = self.world
        dtype = world.dtype
        flock = metrics.flock_metrics(world.pos, world.theta, field_angle)
        info: dict[str, torch.Tensor] = dict(cast(Mapping[str, torch.Tensor], flock))
        mean_distance = distance.mean(-1)
        info.update(
            robot_collisions=world.robot_contact.sum(-1).to(dtype),
            wall_collisions=world.wall_contact.sum(-1).to(dtype),
            progress=1.0 - mean_distance / self.start_distance.clamp(min=_FIELD_TINY),
            distance_travelled=self.travelled.mean(-1),
            goal_reached=self.goal_reached.to(dtype),
            time=self.steps.to(dtype) * self.config.dt,
            arrived_fraction=inside.to(dtype).mean(-1),
            contact_events=events.sum(-1).to(dtype),
            distance_to_goal=mean_distance,
            time_bound=self.time_bound,
        )
        return torch.stack([info[k] for k in INFO_KEYS_V1], dim=1)

    def _info_table(self, path_angle: torch.Tensor, centroid_arc: torch.Tensor) -> torch.Tensor:
        """(B, len(INFO_KEYS)) metrics of the worlds as they are now, from the robots' path
        tangents (B, n) and the centroid's arc length (B,): the torch definition."""
        world = self.world
        flock = metrics.flock_metrics(world.pos, world.theta, path_angle)
        # every FlockMetrics value is a (B,) tensor; a TypedDict reads as Mapping[str, object]
        info: dict[str, torch.Tensor] = dict(cast(Mapping[str, torch.Tensor], flock))
        dtype = world.dtype
        info.update(
            robot_collisions=world.robot_contact.sum(-1).to(dtype),
            wall_collisions=world.wall_contact.sum(-1).to(dtype),
            progress=centroid_arc / self.path.length,
            distance_travelled=self.travelled.mean(-1),
            goal_reached=self.goal_reached.to(dtype),
            time=self.steps.to(dtype) * self.config.dt,
        )
        return torch.stack([info[k] for k in INFO_KEYS], dim=1)

    def info_now(self) -> dict[str, torch.Tensor]:
        """The [`INFO_KEYS`][flockzoo.batched.INFO_KEYS] metrics of the worlds as they are now, (B,)
        each.

        A step's info describes the state after that step; this is the same for the state a
        reset left, so adapters can report metrics from the first observation on (TorchRL's
        `PettingZooWrapper` builds its info specs from the reset infos)."""
        if self.config.version == 1:
            world = self.world
            distance, field_angle = self.sample_field(world.pos)
            inside = (world.pos - self.path.goal).norm(dim=-1) <= self.map.goal_radius
            events = torch.zeros_like(inside)
            table = self._info_table_v1(field_angle, distance, inside, events)
            return dict(zip(INFO_KEYS_V1, table.unbind(1), strict=True))
        centroid = self.world.pos.mean(1, keepdim=True)
        angles, arcs = self._project(torch.cat((self.world.pos, centroid), dim=1))
        table = self._info_table(angles[:, :-1], arcs[:, -1])
        return dict(zip(INFO_KEYS, table.unbind(1), strict=True))

    def _step_arrays(self, action: np.ndarray) -> tuple[np.ndarray, ...]:
        """[`step`][flockzoo.batched.BatchedFlock.step] for callers that checked `action` already: a
        C-contiguous (B, n, 2) array of the world dtype, finite, after
        [`reset`][flockzoo.batched.BatchedFlock.reset] (numba backend only).

        The PettingZoo env's fast path: no tensor round trips on the way in or out. Returns
        numpy (obs, reward, info_table, terminated, truncated); obs is new on every step (the
        caller keeps it), the other four are buffers this env overwrites on its next
        `_step_arrays` call. Same arithmetic and random draws as
        [`step`][flockzoo.batched.BatchedFlock.step], bit for bit.
        """
        buffers = self._fast_buffers
        if buffers is None:
            b, n = self.num_envs, self.n_agents
            dtype = self.world.numpy_dtype
            clamped = torch.empty((b, n, 2), dtype=self.world.dtype)
            u = torch.empty((b, n), dtype=self.world.dtype)
            outputs = (
                np.empty((b, n), dtype=dtype),
                np.empty((b, len(self.info_keys)), dtype=dtype),
                np.empty(b, dtype=np.bool_),
                np.empty(b, dtype=np.bool_),
            )
            lidar = np.empty((b, n, self.config.lidar_beams), dtype=dtype)
            buffers = self._fast_buffers = (clamped, clamped.numpy(), u, u.numpy(), lidar, outputs)
        clamped, clamped_np, u, u_np, lidar, outputs = buffers
        np.minimum(np.maximum(action, -1.0, out=clamped_np), 1.0, out=clamped_np)  # clamp
        torch.rand(u.shape, generator=self._generator, dtype=u.dtype, out=u)
        world = self.world
        config = self.config
        noisy = config.lidar_noise_std > 0 or config.lidar_dropout > 0
        obs = np.empty((self.num_envs, self.n_agents, self.obs_dim), dtype=np.float32)
        if (
            self.num_envs == 1
            and config.action_frame == "body"
            and not noisy
            and not scans_in_parallel(1, self.n_agents, len(world.segments))
        ):
            self._step_fused(clamped_np, u_np, lidar, obs, outputs)
        else:
            prev = world.arrays()[0]
            if config.action_frame == "body":
                world.step_arrays(clamped_np, u_np)
            else:
                world.step_arrays(self._body_frame(clamped).numpy(), u_np)
            steps = self._numba_views().steps  # self.steps, through its numpy view
            steps += 1
            world.lidar_array(lidar)  # the buffer: only the task kernel reads it
            if noisy:
                lidar = task.sensor_noise(torch.from_numpy(lidar), config, self._generator).numpy()
            self._task_compiled(prev, lidar, clamped_np, obs, *outputs)
        self._obs = torch.from_numpy(obs)
        return (obs, *outputs)

    def _step_fused(
        self,
        action: np.ndarray,
        u: np.ndarray,
        lidar: np.ndarray,
        obs: np.ndarray,
        outputs: tuple[np.ndarray, ...],
    ) -> None:
        """`_step_arrays`' step into `obs` and `outputs` as one compiled call
        (`flockzoo.sim._step_kernel`), for one world
        whose kernels all run serially: the same kernels in the same order, so the same
        numbers bit for bit, without the Python calls between them (docs/performance.md
        gives the time it saves)."""
        world = self.world
        pos, theta = world.arrays()[:2]
        segments, dynamics, spec = world.kernel_inputs()
        cos_tab, sin_tab = beam_table(spec.n_beams)
        views = self._numba_views()
        new_state = new_world_state(pos, theta)
        physics = (
            pos,
            theta,
            action,
            u,
            segments,
            dynamics,
            new_state,
            spec.radius,
            spec.range_min,
            spec.range_max,
            cos_tab,
            sin_tab,
            GRID_MIN_ROBOTS,
            GRID_OCCUPANCY,
            lidar,
            views.steps,
            views.travelled,
            views.goal_reached,
        )
        if self.config.version == 1:
            _step_kernel.step_serial_v1(
                *physics,
                views.field_state,
                views.path_arrays,
                self.map.field_arrays,
                self.map.field_values,
                obs,
                *outputs,
            )
        else:
            _step_kernel.step_serial(
                *physics,
                views.centroid_arc,
                views.path_arrays,
                self.map.task_values,
                obs,
                *outputs,
            )
        world.adopt(new_state)

    def _finish_compiled(
        self, prev: torch.Tensor, lidar: torch.Tensor, action: torch.Tensor
    ) -> FlockStep:
        """The same task step as `_finish_torch` in one compiled call (CPU)."""
        b, n = self.num_envs, self.n_agents
        dtype = self.world.numpy_dtype
        obs = np.empty((b, n, self.obs_dim), dtype=np.float32)
        rew = np.empty((b, n), dtype=dtype)
        table = np.empty((b, len(self.info_keys)), dtype=dtype)
        terminated = np.empty(b, dtype=np.bool_)
        truncated = np.empty(b, dtype=np.bool_)
        self._task_compiled(
            prev.numpy(), lidar.numpy(), action.numpy(), obs, rew, table, terminated, truncated
        )
        self._obs = torch.from_numpy(obs)
        return FlockStep(
            self._obs,
            torch.from_numpy(rew),
            torch.from_numpy(terminated),
            torch.from_numpy(truncated),
            torch.from_numpy(table),
        )

    def _task_compiled(
        self,
        prev: np.ndarray,
        lidar: np.ndarray,
        action: np.ndarray,
        obs: np.ndarray,
        rew: np.ndarray,
        table: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> None:
        """The compiled task step and metrics, written into the given output arrays: prev
        (B, n, 2) positions before the step, lidar (B, n, beams) ranges after any noise."""
        world = self.world
        pos, theta, v, omega, robot_contact, wall_contact = world.arrays()
        steps, travelled, goal_reached, centroid_arc, path_arrays, field_state = self._numba_views()
        if self.config.version == 1:
            _field_task_kernels.task_step(
                pos,
                prev,
                theta,
                v,
                omega,
                lidar,
                action,
                robot_contact,
                wall_contact,
                steps,
                travelled,
                goal_reached,
                *field_state,
                *path_arrays,
                *self.map.field_arrays,
                self.map.field_values,
                obs,
                rew,
                table,
                terminated,
                truncated,
            )
            return
        _task_kernels.task_step(
            pos,
            prev,
            theta,
            v,
            omega,
            lidar,
            action,
            robot_contact,
            wall_contact,
            steps,
            travelled,
            goal_reached,
            centroid_arc,
            *path_arrays,
            self.map.task_values,
            obs,
            rew,
            table,
            terminated,
            truncated,
        )

    def state(self) -> torch.Tensor:
        """(B, k, k, C) global state grid for centralized critics."""
        return task.state_grid(
            self.world.pos, self.world.theta, self.map.bounds, self.config.state_occupancy
        )


_FIELD_TINY = 1e-9
"""[m] Floor of the reset distance that flock_v1's `progress` divides by (a flock spawned in
the goal region)."""

_MAP_DRAWS = 16
"""Map seeds drawn per reset before `FlockConfig.map_seeds` gives up on a population."""


def action_values(action: torch.Tensor) -> torch.Tensor:
    """A tensor of actions as dense real numbers that convert to float32 and numpy: a sparse
    (or other non-strided) tensor is made dense, bfloat16 and float16 become float32.

    Raises:
        TypeError: bool or complex data, or a meta tensor (it has a shape but no values).
    """
    if action.dtype == torch.bool or action.is_complex():
        raise TypeError(f"action must hold real numbers, got a tensor of dtype {action.dtype}")
    if action.is_meta:
        raise TypeError("action must hold values, got a tensor on the meta device (shape only)")
    if action.layout != torch.strided:
        action = action.to_dense()
    if action.dtype in (torch.bfloat16, torch.float16):
        action = action.to(torch.float32)
    return action


def _action_tensor(action: Any, device: torch.device) -> torch.Tensor:
    """`action` as a tensor on `device`, refusing anything that is not real numbers.

    Tensors that track gradients are detached (actions come from policies; physics never
    differentiates). Bool, complex, string and object data raise `TypeError`.
    """
    if isinstance(action, torch.Tensor):
        return action_values(action.detach()).to(device)
    kind = getattr(getattr(action, "dtype", None), "kind", None)
    if kind is not None and kind not in "fiu":
        raise TypeError(f"action must hold real numbers, got an array of dtype {action.dtype}")
    try:
        array = np.asarray(action)
    except (TypeError, ValueError) as error:
        raise TypeError(f"action must be a numeric (B, n, 2) array or tensor: {error}") from error
    if array.dtype.kind not in "fiu":
        raise TypeError(
            f"action must hold real numbers, got {type(action).__name__} of dtype {array.dtype}"
        )
    return torch.as_tensor(array, device=device)
