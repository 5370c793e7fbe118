"""Every setting of a flockzoo world, in one frozen dataclass.

Why one object: the PettingZoo env, the batched TorchRL env, the baselines and the trainer
must agree on robot size, LiDAR layout and reward constants. Passing a single immutable
`FlockConfig` around (and exposing it as `env.config`) makes that agreement checkable,
and `FlockConfig.from_options` turns user keyword arguments into one, rejecting unknown
names instead of silently ignoring a typo.

Defaults are the TurtleBot3 Burger (body radius, speed limits) with its LDS-01 LiDAR, and the
paper's reward constants (`beta = 0.1`, reward cap 200). Units are SI: metres, seconds,
radians.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Any


@dataclass(frozen=True)
class FlockConfig:
    """Robot, sensor, dynamics and reward settings shared by every flockzoo component."""

    # --- robots (TurtleBot3 Burger) -------------------------------------------------------
    robot_radius: float = 0.105
    """Body radius r [m]; robots touch at centre distance 2r, a wall at distance r."""
    max_linear_speed: float = 0.22
    """Speed limit v_max [m/s]; actions are scaled by it."""
    max_angular_speed: float = 2.84
    """Turn-rate limit w_max [rad/s] of the differential-drive controller."""
    dt: float = 0.1
    """Control period [s]; one env step advances the world by dt."""
    cruise_speed: float = 0.11
    """Wild-motion speed [m/s]: with a zero action a robot keeps moving at it, and restarts at it
    after a contact (the paper's 'restarts at the same previous velocity')."""
    heading_gain: float = 4.0
    """Proportional gain [1/s] turning heading error into angular velocity."""
    contact_turn_spread: float = 2.5
    """Width [rad] of the random new heading after a contact, centred on the direction pointing
    away from it; below pi, so the new heading always points away."""

    # --- LiDAR (LDS-01) -------------------------------------------------------------------
    lidar_beams: int = 36
    """Evenly spaced beams over 360 degrees, beam 0 along the robot's heading, counter-clockwise."""
    lidar_range_min: float = 0.12
    """Shortest range the sensor reports [m]; closer hits read as this value."""
    lidar_range_max: float = 3.5
    """Longest range [m]; beams that hit nothing read as this value."""
    lidar_noise_std: float = 0.0
    """Std of Gaussian range noise [m] (seeded); 0 disables it."""
    lidar_dropout: float = 0.0
    """Probability that a beam reads max range (seeded dropout); 0 disables it."""
    path_lookahead: float = 0.0
    """Beyond the paper: when > 0, the observation ends in two more values, sin and cos of
    theta - psi, psi the direction from the robot's nearest path point to the path point this
    many metres [m] of arc beyond it (the goal once that is nearer). The paper's observation
    holds the path tangent where the robot is, so a robot only turns once it is in a bend;
    this lets it see the bend coming. 0 keeps the paper's observation."""

    # --- linear neighbour law ---------------------------------------------------------------
    neighbour_range: float = 1.2
    """Robots closer than this [m] (centre to centre) are neighbours."""
    neighbour_spacing: float = 0.5
    """Preferred centre distance d0 [m]: closer pushes apart, farther pulls together."""
    neighbour_gain: float = 0.3
    """Gain k [1/s]: velocity contribution k * (d - d0) toward each neighbour, averaged."""

    # --- reward (exact formula in docs/environment.md) ---------------------------------------
    reward_r0: float = 100.0
    """Constant R0 of the reward, so that it stays away from low saturation."""
    reward_alpha: float = 5.0
    """Weight alpha of the alignment term alpha / (A_r - A + eps)."""
    reward_beta: float = 0.1
    """Weight beta of the mean action magnitude (the paper's best value)."""
    reward_max: float = 200.0
    """Cap R_max: the reward never exceeds it."""
    reward_eps: float = 1e-3
    """eps in the alignment term; keeps it finite at perfect alignment."""
    reward_speed: float = 80.0
    """Weight w_v of the motion term added after the cap (flock_v0 default 40). flock_v1:
    progress along the navigation field, w_v x mean_i clip((D(x_i,t-1) - D(x_i,t)) /
    (v_max dt), -1, 1), potential-based shaping on D; flock_v0: the velocity made good along
    the path tangent, mean_i clip(v_i cos(theta_i - phi_i) / v_max, -1, 1). The capped part
    is capped at R_max - w_v, so a still flock facing the goal earns at most R_max - w_v and
    only one that also moves toward the goal at v_max reaches R_max; 0 drops the term (and
    the reward can then be won standing still)."""
    reward_goal: float = 0.0
    """flock_v0 only (its default 1): arrival bonus, on the step the flock reaches the goal
    every robot's reward adds reward_goal x R_max x (max_cycles - t), t the steps taken.
    flock_v1 has no bonus (its per-step reward is a cost, so arriving sooner pays by
    itself) and refuses a non-zero value."""
    reward_progress: float = 0.0
    """flock_v0 only: weight of a progress term added after the cap, weight * (gain of the
    flock centroid's arc length along the path this step) / (v_max * dt); 0 keeps the
    paper's reward. flock_v1 pays progress in its motion term and refuses a non-zero value."""
    reward_contact: float = 0.5
    """Cost of contacts (with a robot, wall or obstacle; flock_v0 default 0). flock_v1: [s of
    return] per contact event (a robot whose contact starts this step), averaged over the
    flock for the team reward; flock_v0: subtracted after the cap for each robot in contact
    this step (its own with per_agent_reward, else weight x the fraction in contact)."""
    per_agent_reward: bool = False
    """False: every robot gets the team reward. True: each robot's own alignment term."""

    # --- task ------------------------------------------------------------------------------
    version: int = 1
    """Task version: 1 = flock_v1 (reference direction and progress from the navigation
    field, a per-step reward that is a cost so the return orders flocks by time to goal,
    success when `success_fraction` of the robots are in the goal region), 0 = flock_v0 (the
    polyline path's tangent, the arrival bonus, success when the centroid is in the goal).
    Set by the module an env comes from (`flockzoo.flock_v1`, `flockzoo.flock_v0`);
    `FlockConfig.from_options` starts from that version's defaults (`VERSION_DEFAULTS`)."""
    success_fraction: float = 0.9
    """flock_v1: the episode succeeds (every robot terminates) when at least this fraction of
    the robots is inside the goal region; a goal region that cannot hold that many robots at
    the flock's spacing is refused when the env is built."""
    action_frame: str = "body"
    """Frame of the action (vx, vy) / v_max: "body" (docs/environment.md: x along the robot's
    heading, y to its left) or "world" (x and y of the arena, as the paper's centralized CNN
    actor emits its velocity components). Either is turned into the same body-frame desired
    velocity before the controller, so the dynamics and the reward do not depend on it."""
    max_cycles: int = 1000
    """Truncation horizon in steps (one paper 'epoch')."""
    state_occupancy: bool = False
    """Add a fourth state() channel that is 1 where a grid cell holds a robot."""
    map_seeds: str = "fixed"
    """Which map each episode of a seeded scenario (obstacles, the procedural family) runs on.
    "fixed": the map of scenario_seed, for the life of the env. "train": every reset of all
    worlds draws a fresh map seed below 1_000_000 (the training maps) from a stream seeded by
    the reset seed, so the same seeds give the same maps. "held_out": the same from 1_000_000
    upwards (the evaluation maps, flockzoo.scenarios.procedural.EVAL_SEED_START), never a
    training map. A reset of only some worlds keeps the map (the worlds share it)."""

    # --- rendering -------------------------------------------------------------------------
    render_beams: bool = False
    """Draw every robot's LiDAR beams in rendered frames (busy at large n)."""
    render_field: bool = False
    """flock_v1: draw the navigation field's direction phi under the robots in rendered
    frames (faint arrows)."""

    def __post_init__(self) -> None:
        for name, spec in FIELD_SPECS.items():
            object.__setattr__(self, name, spec.check(f"FlockConfig.{name}", getattr(self, name)))
        # relations between fields
        if self.lidar_range_min >= self.lidar_range_max:
            raise ValueError(
                f"FlockConfig.lidar_range_min ({self.lidar_range_min}) must be below "
                f"lidar_range_max ({self.lidar_range_max})"
            )
        if self.cruise_speed > self.max_linear_speed:
            raise ValueError(
                f"FlockConfig.cruise_speed ({self.cruise_speed}) exceeds max_linear_speed "
                f"({self.max_linear_speed})"
            )
        # Contacts are detected on the proposed end-of-step pose, so one step must be shorter
        # than a body radius or a robot could tunnel through a thin wall or another robot.
        if self.max_linear_speed * self.dt >= self.robot_radius:
            raise ValueError(
                "FlockConfig: max_linear_speed * dt "
                f"({self.max_linear_speed * self.dt:.4f} m) must be below robot_radius "
                f"({self.robot_radius} m), otherwise robots can pass through each other"
            )
        if self.reward_max <= self.reward_r0:
            raise ValueError(
                f"FlockConfig.reward_max ({self.reward_max}) must exceed "
                f"reward_r0 ({self.reward_r0})"
            )
        if self.version == 1:
            for name in V0_ONLY:
                if getattr(self, name) != 0.0:
                    raise ValueError(
                        f"FlockConfig.{name} is a flock_v0 option; flock_v1 has no such term "
                        f"(got {getattr(self, name)!r}; docs/environment.md has the v1 reward)"
                    )
        if self.reward_speed >= self.reward_max - self.reward_r0:
            raise ValueError(
                f"FlockConfig.reward_speed ({self.reward_speed}) must be below reward_max - "
                f"reward_r0 ({self.reward_max - self.reward_r0}): the capped part is capped at "
                "reward_max - reward_speed"
            )

    @classmethod
    def defaults(cls, version: int = 1) -> FlockConfig:
        """The default config of task `version` (0 or 1): `VERSION_DEFAULTS` over the field
        defaults."""
        if version not in VERSION_DEFAULTS:
            raise ValueError(
                f"FlockConfig.version must be one of {sorted(VERSION_DEFAULTS)}, got {version!r}"
            )
        return cls(version=version, **VERSION_DEFAULTS[version])

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names accepted by [`from_options`][flockzoo.config.FlockConfig.from_options]."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_options(cls, options: dict[str, Any], base: FlockConfig | None = None) -> FlockConfig:
        """Build a config from keyword options, raising `TypeError` on an unknown name."""
        known = set(cls.field_names())
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(
                f"unknown flockzoo option(s) {unknown}{_did_you_mean(unknown, known)}; "
                f"valid options are: {sorted(known)}"
            )
        if base is None:
            base = cls.defaults(
                FIELD_SPECS["version"].check("FlockConfig.version", options.get("version", 1))
            )
        elif "version" in options and options["version"] != base.version:
            # another version's defaults, then the base's explicitly differing values
            changed = {
                f.name: getattr(base, f.name)
                for f in fields(cls)
                if getattr(base, f.name) != getattr(cls.defaults(base.version), f.name)
            }
            base = dataclasses.replace(cls.defaults(options["version"]), **changed)
        return dataclasses.replace(base, **options)


VERSION_DEFAULTS: dict[int, dict[str, Any]] = {
    1: {},
    0: {"reward_speed": 40.0, "reward_goal": 1.0, "reward_contact": 0.0},
}
"""Per task version, the fields whose default differs from the dataclass's (flock_v1's)."""

V0_ONLY = ("reward_goal", "reward_progress")
"""Fields that only flock_v0 has a term for; flock_v1 refuses a non-zero value."""

POLICY_INTERFACE = ("action_frame", "lidar_beams", "lidar_range_min", "lidar_range_max",
                    "path_lookahead", "state_occupancy")  # fmt: skip
"""FlockConfig fields that change what a trained policy reads (the observation layout and its
scaling, the state channels) or what its action means (the frame). A checkpoint only runs
correctly in an env with the values it was trained with, so evaluating it elsewhere (a sweep,
a tuning comparison) applies these from the checkpoint; every other field (reward, dynamics,
sensing noise) is the task's and stays as the evaluation sets it."""


@dataclass(frozen=True)
class FieldSpec:
    """Type and allowed range of one setting: the one validation rule of every config field.

    `kind` is `bool`, `int`, `float` or `str` (one of `choices`). Booleans must be
    real `bool` (not `"0"` or `1`), ints real integers (not `True`, not `2.0`),
    floats real numbers (ints accepted, not strings, not bools, never NaN or inf).
    `low`/`high` bound numbers; `low_open` / `high_open` make a bound exclusive. Every
    number has a finite upper bound so that no setting can overflow float32 arithmetic in the
    simulation, and every quantity the simulation divides by (speeds, ranges, `dt`,
    `reward_eps`) a small positive lower bound
    instead of just `> 0`, so that it cannot underflow to zero in float32.
    """

    kind: type
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    """The allowed values of a `str` field."""

    def allowed(self) -> str:
        """The allowed values in words, e.g. `'a float in (0, 10]'`."""
        if self.kind is bool:
            return "a bool (True or False)"
        if self.kind is str:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        kind = "an int" if self.kind is int else "a float"
        return f"{kind} in {left}{self.low:g}, {self.high:g}{right}"

    def check(self, name: str, value: Any) -> Any:
        """`value` as a plain `bool`/`int`/`float`, or an error naming `name`.

        Raises:
            TypeError: the value has the wrong type.
            ValueError: the value is NaN, infinite or outside the range.
        """
        if self.kind is bool:
            if _is_bool(value):
                return bool(value)
            raise TypeError(f"{name} must be {self.allowed()}, got {shown(value)}")
        if self.kind is str:
            if not isinstance(value, str):
                raise TypeError(f"{name} must be {self.allowed()}, got {shown(value)}")
            if value not in self.choices:
                raise ValueError(f"{name} must be {self.allowed()}, got {shown(value)}")
            return str(value)
        if _is_bool(value) or isinstance(value, str | bytes):
            raise TypeError(f"{name} must be {self.allowed()}, got {shown(value)}")
        if self.kind is int:
            if not isinstance(value, numbers.Integral):
                raise TypeError(f"{name} must be {self.allowed()}, got {shown(value)}")
            number: float = int(value)
        else:
            if not isinstance(value, numbers.Real):
                raise TypeError(f"{name} must be {self.allowed()}, got {shown(value)}")
            try:
                number = float(value)
            except OverflowError:  # an int past float's range, e.g. 10**400
                raise ValueError(f"{name} must be {self.allowed()}, got {shown(value)}") from None
            if not math.isfinite(number):
                raise ValueError(f"{name} must be {self.allowed()}, got {shown(value)}")
        too_low = self.low is not None and (
            number <= self.low if self.low_open else number < self.low
        )
        too_high = self.high is not None and (
            number >= self.high if self.high_open else number > self.high
        )
        if too_low or too_high:
            raise ValueError(f"{name} must be {self.allowed()}, got {shown(value)}")
        return number


def shown(value: Any, limit: int = 60) -> str:
    """`repr(value)` for an error message, cut to about `limit` characters: a 5000-digit
    integer would fill the screen (and its repr alone raises past Python's digit limit)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**limit:
        digits = len(str(abs(value))) if abs(value) < 10**4000 else "over 4000"
        return f"an integer of {digits} digits"
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def _is_bool(value: Any) -> bool:
    """A Python or numpy bool (numpy is not imported just for this check)."""
    kind = type(value)
    return kind is bool or (kind.__module__ == "numpy" and kind.__name__ in ("bool", "bool_"))


_MAX_LENGTH = 1e4
"""Upper bound [m] of every length and range: 10 km, far beyond any arena flockzoo simulates in
float32 (see `docs/scenarios.md`, coordinates far from the origin), and far below overflow."""
_MAX_SPEED = 100.0
"""Upper bound [m/s] of the linear speeds (and [rad/s] / 10 of the turn rate)."""
_MAX_WEIGHT = 1e6
"""Upper bound of every reward constant and gain (magnitude)."""

FIELD_SPECS: dict[str, FieldSpec] = {
    "robot_radius": FieldSpec(float, 1e-3, 10.0),
    "max_linear_speed": FieldSpec(float, 1e-3, _MAX_SPEED),
    "max_angular_speed": FieldSpec(float, 1e-3, 10 * _MAX_SPEED),
    "dt": FieldSpec(float, 1e-4, 10.0),
    "cruise_speed": FieldSpec(float, 0.0, _MAX_SPEED),
    "heading_gain": FieldSpec(float, 0.0, _MAX_WEIGHT),
    "contact_turn_spread": FieldSpec(float, 0.0, math.pi, high_open=True),
    "lidar_beams": FieldSpec(int, 1, 4096),
    "lidar_range_min": FieldSpec(float, 0.0, _MAX_LENGTH),
    "lidar_range_max": FieldSpec(float, 1e-3, _MAX_LENGTH),
    "lidar_noise_std": FieldSpec(float, 0.0, _MAX_LENGTH),
    "lidar_dropout": FieldSpec(float, 0.0, 1.0, high_open=True),
    "path_lookahead": FieldSpec(float, 0.0, _MAX_LENGTH),
    "neighbour_range": FieldSpec(float, 1e-3, _MAX_LENGTH),
    "neighbour_spacing": FieldSpec(float, 0.0, _MAX_LENGTH),
    "neighbour_gain": FieldSpec(float, 0.0, _MAX_WEIGHT),
    "reward_r0": FieldSpec(float, -_MAX_WEIGHT, _MAX_WEIGHT),
    "reward_alpha": FieldSpec(float, 0.0, _MAX_WEIGHT),
    "reward_beta": FieldSpec(float, 0.0, _MAX_WEIGHT),
    "reward_max": FieldSpec(float, -_MAX_WEIGHT, _MAX_WEIGHT),
    "reward_eps": FieldSpec(float, 1e-6, _MAX_WEIGHT),
    "reward_progress": FieldSpec(float, -_MAX_WEIGHT, _MAX_WEIGHT),
    "reward_contact": FieldSpec(float, 0.0, _MAX_WEIGHT),
    "reward_speed": FieldSpec(float, 0.0, _MAX_WEIGHT),
    "reward_goal": FieldSpec(float, 0.0, _MAX_WEIGHT),
    "per_agent_reward": FieldSpec(bool),
    "version": FieldSpec(int, 0, 1),
    "success_fraction": FieldSpec(float, 0.0, 1.0, low_open=True),
    "action_frame": FieldSpec(str, choices=("body", "world")),
    "max_cycles": FieldSpec(int, 1, 10**9),
    "state_occupancy": FieldSpec(bool),
    "map_seeds": FieldSpec(str, choices=("fixed", "train", "held_out")),
    "render_beams": FieldSpec(bool),
    "render_field": FieldSpec(bool),
}
"""Type and range of every [`FlockConfig`][flockzoo.config.FlockConfig] field (one row per field; a
test checks that the table and the dataclass name the same fields). `docs/environment.md` lists
them."""


def check_seed(seed: Any, name: str = "seed") -> int | None:
    """`seed` as a plain int, or None; an error naming `name` for anything else.

    A seed is None (fresh OS entropy) or an integer >= 0 (numpy integers accepted, bools not:
    `True` is almost always a mistake for `1`).

    Raises:
        TypeError: not None and not an integer.
        ValueError: a negative integer.
    """
    if seed is None:
        return None
    if _is_bool(seed) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"{name} must be None or an int >= 0, got {seed!r}")
    if seed < 0:
        raise ValueError(f"{name} must be None or an int >= 0, got {seed!r}")
    return int(seed)


_ENV_ARGUMENTS = ("n_agents", "num_envs", "scenario", "seed", "scenario_seed", "device", "dtype",
                  "backend", "render_mode", "config")  # fmt: skip
"""What the env constructors take beside the options: suggested for a near miss too."""


def did_you_mean(unknown: Iterable[str], known: Iterable[str]) -> str:
    """` (did you mean 'lidar_beams'?)` for the unknown names with a near valid one among
    `known`, or an empty string: the hint of every refused option name (env options, actor
    options)."""
    import difflib

    names = sorted(known)
    pairs = [(u, difflib.get_close_matches(u, names, n=1, cutoff=0.6)) for u in unknown]
    hints = [f"{near[0]!r} for {u!r}" for u, near in pairs if near]
    return f" (did you mean {', '.join(hints)}?)" if hints else ""


def _did_you_mean(unknown: list[str], known: set[str]) -> str:
    """`did_you_mean` over the env's options and constructor arguments."""
    return did_you_mean(unknown, known | set(_ENV_ARGUMENTS))
