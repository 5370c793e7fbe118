"""Every setting of a flockzoo world, in one frozen dataclass.

Why one object: the PettingZoo env, the batched TorchRL env, the baselines and the trainer
must agree on robot size, LiDAR layout and reward constants. Passing a single immutable
``FlockConfig`` around (and exposing it as ``env.config``) makes that agreement checkable,
and ``FlockConfig.from_options`` turns user keyword arguments into one, rejecting unknown
names instead of silently ignoring a typo.

Defaults are the TurtleBot3 Burger (body radius, speed limits) with its LDS-01 LiDAR, and the
paper's reward constants (``beta = 0.1``, reward cap 200). Units are SI: metres, seconds,
radians.
"""

from __future__ import annotations

import dataclasses
import math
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

    # --- linear neighbour law ---------------------------------------------------------------
    neighbour_range: float = 1.2
    """Robots closer than this [m] (centre to centre) are neighbours."""
    neighbour_spacing: float = 0.5
    """Preferred centre distance d0 [m]: closer pushes apart, farther pulls together."""
    neighbour_gain: float = 0.3
    """Gain k [1/s]: velocity contribution k * (d - d0) toward each neighbour, averaged."""

    # --- reward (SPEC section 5; exact formula in docs/environment.md) ----------------------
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
    reward_speed: float = 40.0
    """Weight w_v of the speed term added after the cap: w_v x the flock's velocity made good
    along the path, mean_i clip(v_i cos(theta_i - phi_i) / v_max, -1, 1). The capped part is
    capped at R_max - w_v, so a still flock facing the path earns at most R_max - w_v and
    only one that also moves along it at v_max reaches R_max; 0 drops the term (and the
    reward can then be won standing still)."""
    reward_goal: float = 1.0
    """Arrival bonus: on the step the flock reaches the goal, every robot's reward adds
    reward_goal x R_max x (max_cycles - t), t the steps taken, so the episode's undiscounted
    return is as if the flock earned R_max in every step it saved (reaching the goal sooner
    scores higher, and terminating never forfeits reward); 0 disables it."""
    reward_progress: float = 0.0
    """Beyond the paper: weight of a progress term added after the cap, weight * (gain of the
    flock centroid's arc length along the path this step) / (v_max * dt), so about +weight
    per step at full speed along the path; 0 keeps the paper's reward."""
    reward_contact: float = 0.0
    """Beyond the paper: penalty subtracted after the cap for each robot in contact (with a
    robot, wall or obstacle) this step: its own contact with per_agent_reward, else weight x
    the fraction of the flock in contact. The paper's reward ignores contacts, so nothing
    teaches a policy to avoid them; 0 keeps the paper's reward."""
    per_agent_reward: bool = False
    """False: every robot gets the team reward. True: each robot's own alignment term."""

    # --- task ------------------------------------------------------------------------------
    max_cycles: int = 1000
    """Truncation horizon in steps (one paper 'epoch')."""
    state_occupancy: bool = False
    """Add a fourth state() channel that is 1 where a grid cell holds a robot."""

    # --- rendering -------------------------------------------------------------------------
    render_beams: bool = False
    """Draw every robot's LiDAR beams in rendered frames (busy at large n)."""

    def __post_init__(self) -> None:
        positive = (
            "robot_radius",
            "max_linear_speed",
            "max_angular_speed",
            "dt",
            "lidar_range_max",
            "neighbour_range",
            "reward_eps",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"FlockConfig.{name} must be a finite number > 0, got {value!r}")
        for name in (
            "cruise_speed",
            "lidar_range_min",
            "lidar_noise_std",
            "neighbour_gain",
            "neighbour_spacing",
            "heading_gain",
            "reward_alpha",
            "reward_beta",
            "reward_contact",
            "reward_speed",
            "reward_goal",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"FlockConfig.{name} must be a finite number >= 0, got {value!r}")
        if not isinstance(self.lidar_beams, int) or self.lidar_beams < 1:
            raise ValueError(
                f"FlockConfig.lidar_beams must be an int >= 1, got {self.lidar_beams!r}"
            )
        if not isinstance(self.max_cycles, int) or self.max_cycles < 1:
            raise ValueError(f"FlockConfig.max_cycles must be an int >= 1, got {self.max_cycles!r}")
        if self.lidar_range_min >= self.lidar_range_max:
            raise ValueError(
                f"FlockConfig.lidar_range_min ({self.lidar_range_min}) must be below "
                f"lidar_range_max ({self.lidar_range_max})"
            )
        if not 0.0 <= self.contact_turn_spread < math.pi:
            raise ValueError(
                "FlockConfig.contact_turn_spread must be in [0, pi), "
                f"got {self.contact_turn_spread}"
            )
        if not 0.0 <= self.lidar_dropout < 1.0:
            raise ValueError(
                f"FlockConfig.lidar_dropout must be in [0, 1), got {self.lidar_dropout}"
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
        if self.reward_speed >= self.reward_max - self.reward_r0:
            raise ValueError(
                f"FlockConfig.reward_speed ({self.reward_speed}) must be below reward_max - "
                f"reward_r0 ({self.reward_max - self.reward_r0}): the capped part is capped at "
                "reward_max - reward_speed"
            )

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names accepted by :meth:`from_options`."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_options(cls, options: dict[str, Any], base: FlockConfig | None = None) -> FlockConfig:
        """Build a config from keyword options, raising ``TypeError`` on an unknown name."""
        known = set(cls.field_names())
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(
                f"unknown flockzoo option(s) {unknown}; valid options are: {sorted(known)}"
            )
        return dataclasses.replace(base or cls(), **options)
