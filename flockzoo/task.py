"""The flocking task on top of the physics: observation, reward, goal test, state grid.

Everything here is batched (B worlds first) torch and device-agnostic. Nothing here knows of
PettingZoo or TorchRL; the adapters in `flockzoo.envs` only reshape what it returns.

Observation of one robot (float32, `obs_dim = beams + 4`, `beams + 6` with
`FlockConfig.path_lookahead`), see
[`ObservationLayout`][flockzoo.task.ObservationLayout]:

| index [start, end) | name | meaning |
|---|---|---|
| [0, beams) | `lidar` | ranges / range_max, in [range_min/range_max, 1] |
| [beams, beams+1) | `speed` | linear speed / v_max, in [0, 1] |
| [beams+1, beams+2) | `turn_rate` | angular speed / w_max, in [-1, 1] |
| [beams+2, beams+3) | `heading_error_sin` | sin(theta - phi) |
| [beams+3, beams+4) | `heading_error_cos` | cos(theta - phi); 1 when aligned with the path |
| [beams+4, beams+5) | `lookahead_sin` | sin(theta - psi), only with `path_lookahead` > 0 |
| [beams+5, beams+6) | `lookahead_cos` | cos(theta - psi), only with `path_lookahead` > 0 |

LiDAR beam 0 points along the heading, the others follow counter-clockwise; phi is the
direction of the path tangent at the robot's nearest path point; psi is the direction from
that nearest point to the path point `path_lookahead` metres of arc beyond it (the goal once
that is nearer; the tangent at the goal itself), so that a robot sees a bend before it is in
it ([`lookahead_error`][flockzoo.task.lookahead_error]).

Reward (docs/environment.md; the paper's eq. 3 with the sign read from its text, made so that it
cannot be won standing still; docs/environment.md has the derivation and the audit):
`A = mean_i cos(theta_i - phi_i)`, `e = A_r - A` with `A_r = 1`, the flock's velocity
made good along the path `s = mean_i clip(v_i cos(theta_i - phi_i) / v_max, -1, 1)` (v_i
the linear speed driven this step), and

    R = min(R_max - w_v, R0 + alpha / (e + eps) + beta * mean_i ||a_i||) + w_v * s

so R lies in [R0 - w_v, R_max]: the alignment term can reach only R_max - w_v (160 by
default), and only a flock that also moves along the path at v_max earns R_max (200). On the
step the flock reaches the goal every robot's reward adds the arrival bonus
`reward_goal * R_max * (max_cycles - t)` (t the steps taken): the episode's undiscounted
return is as if the flock had earned R_max in every step it saved. `reward_progress` and
`reward_contact` (off by default) add their terms after the cap. With `per_agent_reward`
robot i gets the same formula with its own `e_i = 1 - a_i`, `||a_i||` and `s_i`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from flockzoo.config import FlockConfig
from flockzoo.sim.dynamics import wrap_angle
from flockzoo.sim.path import PathGeometry


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of the local observation vector (module docstring has the table)."""

    beams: int
    lookahead: bool = False
    """The observation ends in the two lookahead values (`FlockConfig.path_lookahead` > 0)."""

    @classmethod
    def from_config(cls, config: FlockConfig) -> ObservationLayout:
        """The layout of the observation an env with `config` produces."""
        return cls(config.lidar_beams, config.path_lookahead > 0)

    @property
    def lidar(self) -> slice:
        return slice(0, self.beams)

    @property
    def speed(self) -> slice:
        return slice(self.beams, self.beams + 1)

    @property
    def turn_rate(self) -> slice:
        return slice(self.beams + 1, self.beams + 2)

    @property
    def heading_error_sin(self) -> slice:
        return slice(self.beams + 2, self.beams + 3)

    @property
    def heading_error_cos(self) -> slice:
        return slice(self.beams + 3, self.beams + 4)

    @property
    def lookahead_sin(self) -> slice:
        return self._lookahead(0)

    @property
    def lookahead_cos(self) -> slice:
        return self._lookahead(1)

    def _lookahead(self, offset: int) -> slice:
        if not self.lookahead:
            raise ValueError(
                "this observation has no lookahead direction (FlockConfig.path_lookahead is 0)"
            )
        return slice(self.beams + 4 + offset, self.beams + 5 + offset)

    @property
    def size(self) -> int:
        return self.beams + (6 if self.lookahead else 4)

    def bounds(self, config: FlockConfig) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 arrays of the observation Box."""
        low = np.full(self.size, -1.0, dtype=np.float32)
        high = np.ones(self.size, dtype=np.float32)
        low[self.lidar] = config.lidar_range_min / config.lidar_range_max
        low[self.speed] = 0.0
        return low, high


def sensor_noise(
    lidar: torch.Tensor, config: FlockConfig, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Seeded Gaussian range noise and beam dropout (each only when enabled), (B, n, beams)."""
    ranges = lidar
    if config.lidar_noise_std > 0:
        noise = torch.randn(
            lidar.shape, generator=generator, device=lidar.device, dtype=lidar.dtype
        )
        ranges = ranges + config.lidar_noise_std * noise
    if config.lidar_dropout > 0:
        drop = torch.rand(lidar.shape, generator=generator, device=lidar.device, dtype=lidar.dtype)
        ranges = torch.where(drop < config.lidar_dropout, config.lidar_range_max, ranges)
    return ranges


def observe(
    lidar: torch.Tensor,
    v: torch.Tensor,
    omega: torch.Tensor,
    heading_error: torch.Tensor,
    config: FlockConfig,
    lookahead_error: torch.Tensor | None = None,
) -> torch.Tensor:
    """Assemble (B, n, obs_dim) float32 observations (module docstring has the layout).

    lidar (B, n, beams) [m] (after [`sensor_noise`][flockzoo.task.sensor_noise]); v, omega,
    heading_error (B, n); lookahead_error (B, n) theta - psi, required exactly when
    `config.path_lookahead` > 0.
    """
    if (lookahead_error is None) != (config.path_lookahead == 0):
        raise ValueError("lookahead_error must be given exactly when config.path_lookahead > 0")
    ranges = lidar.clamp(config.lidar_range_min, config.lidar_range_max) / config.lidar_range_max
    values = [
        v / config.max_linear_speed,
        omega / config.max_angular_speed,
        torch.sin(heading_error),
        torch.cos(heading_error),
    ]
    if lookahead_error is not None:
        values += [torch.sin(lookahead_error), torch.cos(lookahead_error)]
    own = torch.stack(values, dim=-1)
    obs = torch.cat((ranges, own), dim=-1).to(torch.float32)
    # min / max in float32 can round 1 ulp below the Box's low, the float32 of min / max
    low = float(np.float32(config.lidar_range_min / config.lidar_range_max))
    obs[..., : lidar.shape[-1]].clamp_(min=low)
    return obs


def speed_along_path(
    v: torch.Tensor, alignment_per_robot: torch.Tensor, v_max: float
) -> torch.Tensor:
    """Each robot's velocity made good along the path, clip(v_i cos(theta_i - phi_i) / v_max,
    -1, 1), from its driven speed v (B, n) [m/s] and a_i = cos(theta_i - phi_i) (B, n)."""
    return (v * alignment_per_robot / v_max).clamp(-1.0, 1.0)


def reward(
    alignment_per_robot: torch.Tensor,
    action: torch.Tensor,
    speed_along: torch.Tensor,
    config: FlockConfig,
) -> torch.Tensor:
    """(B, n) reward before the arrival bonus from per-robot alignment a_i (B, n), actions
    (B, n, 2) and velocity made good along the path s_i (B, n)
    ([`speed_along_path`][flockzoo.task.speed_along_path]); module docstring."""
    magnitude = action.norm(dim=-1)  # (B, n)
    if config.per_agent_reward:
        error = 1.0 - alignment_per_robot
        act = magnitude
        speed = speed_along
    else:
        error = (1.0 - alignment_per_robot.mean(-1, keepdim=True)).expand_as(alignment_per_robot)
        act = magnitude.mean(-1, keepdim=True).expand_as(magnitude)
        speed = speed_along.mean(-1, keepdim=True).expand_as(speed_along)
    value = config.reward_r0 + config.reward_alpha / (error + config.reward_eps)
    capped = (value + config.reward_beta * act).clamp(max=config.reward_max - config.reward_speed)
    return capped + config.reward_speed * speed


def goal_bonus(at_goal: torch.Tensor, steps: torch.Tensor, config: FlockConfig) -> torch.Tensor:
    """(B,) arrival bonus: `reward_goal * R_max * (max_cycles - t)` where the flock reached
    the goal this step (at_goal (B,) bool, t = steps (B,) taken), else 0."""
    left = (config.max_cycles - steps).clamp(min=0).to(torch.float64)
    bonus = config.reward_goal * config.reward_max * left
    return torch.where(at_goal, bonus, torch.zeros_like(bonus))


def grid_size(n_agents: int) -> int:
    """Side k of the state grid: the smallest k with k * k >= n."""
    return math.isqrt(n_agents - 1) + 1 if n_agents > 1 else 1


# Value of every channel of a grid cell that holds no robot (n not a perfect square).
EMPTY_CELL = -1.0


def state_grid(
    pos: torch.Tensor,
    theta: torch.Tensor,
    bounds: tuple[float, float, float, float],
    occupancy: bool = False,
) -> torch.Tensor:
    """The paper's k x k x C state image, (B, k, k, C) float32.

    Channel 0 = (x - minx) / (maxx - minx), channel 1 = (y - miny) / (maxy - miny), both in
    [0, 1]; channel 2 = theta / pi in [-1, 1); robot i sits at row i // k, column i % k.
    Cells without a robot hold `EMPTY_CELL` (-1) in every channel; the optional channel 3 is
    1 where a robot sits and 0 elsewhere.
    """
    n_worlds, n = theta.shape
    k = grid_size(n)
    minx, miny, maxx, maxy = bounds
    x = (pos[..., 0] - minx) / (maxx - minx)
    y = (pos[..., 1] - miny) / (maxy - miny)
    channels = [x, y, theta / math.pi]
    if occupancy:
        channels.append(torch.ones_like(x))
    cells = torch.stack(channels, dim=-1).to(torch.float32)  # (B, n, C)
    if k * k > n:
        pad = torch.full((n_worlds, k * k - n, len(channels)), EMPTY_CELL, device=pos.device)
        if occupancy:
            pad[..., 3] = 0.0
        cells = torch.cat((cells, pad), dim=1)
    return cells.reshape(n_worlds, k, k, len(channels))


def heading_error(theta: torch.Tensor, path_angle: torch.Tensor) -> torch.Tensor:
    """theta - phi wrapped to [-pi, pi), (B, n)."""
    return wrap_angle(theta - path_angle)


LOOKAHEAD_MIN_DISTANCE = 1e-6
"""[m] Where the lookahead point is this close to the nearest path point (at the goal) psi is
the path tangent: a chord that short has no direction."""


def lookahead_error(
    path: PathGeometry,
    pos: torch.Tensor,
    theta: torch.Tensor,
    path_angle: torch.Tensor,
    arc: torch.Tensor,
    distance: float,
    at_goal: torch.Tensor | None = None,
) -> torch.Tensor:
    """theta - psi (B, n) [rad] (module docstring): psi the direction from each robot's
    nearest path point to the path point `distance` [m] of arc beyond it, the nearest point
    given by its arc length and tangent `arc` and `path_angle` (B, n). With `at_goal` (B, n)
    [rad] (flock_v1: the field's phi), psi is that direction wherever the point ahead is the
    goal (arc + distance reaches the path's end): the chord there runs along the last segment,
    so a flock steered by it drives past the goal instead of into it.

    The direction is the path's, not the bearing from the robot itself: robots side by side
    see the same psi, as they see the same tangent, so steering by it turns a wide flock
    into a bend without pulling every robot onto the path line."""
    ahead = path.point_at(arc + distance) - path.point_at(arc)  # (B, n, 2)
    direction = torch.atan2(ahead[..., 1], ahead[..., 0])
    near = ahead.norm(dim=-1) < LOOKAHEAD_MIN_DISTANCE
    psi = torch.where(near, path_angle, direction)
    if at_goal is not None:
        psi = torch.where(arc + distance >= path.length, at_goal, psi)
    return theta - psi


# --- flock_v1: the navigation field as the reference ----------------------------------------


def field_progress(
    distance_before: torch.Tensor, distance_after: torch.Tensor, config: FlockConfig
) -> torch.Tensor:
    """Each robot's progress along the navigation field this step, (B, n): clip((D(x_{t-1}) -
    D(x_t)) / (v_max dt), -1, 1), 1 for a robot that drove its full step along the shortest
    route. A difference of potentials, so its sum over an episode telescopes to
    (D(x_0) - D(x_T)) / (v_max dt): it cannot be farmed by circling or standing still."""
    step = config.max_linear_speed * config.dt
    return ((distance_before - distance_after) / step).clamp(-1.0, 1.0)


def reward_v1(
    alignment_per_robot: torch.Tensor,
    action: torch.Tensor,
    progress: torch.Tensor,
    contact_events: torch.Tensor,
    config: FlockConfig,
) -> torch.Tensor:
    """(B, n) flock_v1 reward from a_i = cos(theta_i - phi(x_i)) (B, n), actions (B, n, 2),
    field progress p_i (B, n) ([`field_progress`][flockzoo.task.field_progress]) and contact
    events (B, n) bool (a contact that starts this step).

    The paper's eq. 3 with the field as the reference and progress as the motion term,

        R = min(R_max - w_v, R0 + alpha / (e + eps) + beta * mean_i ||a_i||) + w_v * mean_i p_i

    in [R0 - w_v, R_max], is paid as the time it costs: the reward is

        r = -dt * (1 + (R_max - R) / (R_max - R0)) - c * (contact events / n)

    so every step before arrival costs at least dt (a step at the cap costs exactly dt) and
    the goal, which ends the episode, costs nothing more. The return of an episode that
    arrives after T seconds is -T - (w_v / (R_max - R0)) (T - T_bound) - (alignment
    shortfall) - c (contact events per robot), with T_bound = D(x_0) / v_max: arriving
    sooner with no more contacts scores higher. docs/environment.md has the argument.
    With `per_agent_reward` robot i gets the same formula with its own e_i = 1 - a_i,
    ||a_i||, p_i and contact event.
    """
    magnitude = action.norm(dim=-1)  # (B, n)
    events = contact_events.to(alignment_per_robot.dtype)
    if config.per_agent_reward:
        error = 1.0 - alignment_per_robot
        act, moved, hits = magnitude, progress, events
    else:
        error = (1.0 - alignment_per_robot.mean(-1, keepdim=True)).expand_as(alignment_per_robot)
        act = magnitude.mean(-1, keepdim=True).expand_as(magnitude)
        moved = progress.mean(-1, keepdim=True).expand_as(progress)
        hits = events.mean(-1, keepdim=True).expand_as(events)
    value = config.reward_r0 + config.reward_alpha / (error + config.reward_eps)
    capped = (value + config.reward_beta * act).clamp(max=config.reward_max - config.reward_speed)
    eq3 = capped + config.reward_speed * moved
    shortfall = (config.reward_max - eq3) / (config.reward_max - config.reward_r0)
    return -config.dt * (1.0 + shortfall) - config.reward_contact * hits


def reward_v1_range(config: FlockConfig) -> tuple[float, float]:
    """(lowest, highest) flock_v1 reward of one step: highest -dt (aligned, full progress, no
    contact), lowest -dt (1 + (R_max - R0 + w_v) / (R_max - R0)) - c (backwards, misaligned,
    every robot starting a contact)."""
    span = config.reward_max - config.reward_r0
    worst = config.reward_max - (config.reward_r0 - config.reward_speed)
    return -config.dt * (1.0 + worst / span) - config.reward_contact, -config.dt


def robots_needed(n_agents: int, fraction: float) -> int:
    """Robots that must be in the goal region for success: ceil(fraction n), at least 1."""
    return max(1, math.ceil(fraction * n_agents - 1e-9))
