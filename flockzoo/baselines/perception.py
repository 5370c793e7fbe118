"""What a scripted robot can tell from its own observation: beam geometry and neighbours.

A robot senses 360 degrees of LiDAR ranges, its own speed and turn rate, and its heading error
to the path tangent ([`flockzoo.task`][flockzoo.task]). It does **not** sense other robots' headings
or velocities, and the LiDAR does not label what a beam hit. So every controller here infers its
neighbours from the shape of the scan:

* a *neighbour return* is the nearest beam of a short, robot-sized foreground blob: a local
  minimum of the scan whose range jumps up by more than `jump` within the angular half-width
  a robot disc would cover at that range, on **both** sides. A wall or a large obstacle face
  gives a smooth run of ranges without such jumps and is not counted; a robot standing against
  a wall, one hidden behind another, or one too far to be hit by any beam (a 0.21 m disc
  spans less than the 10 degree beam spacing beyond about 1.2 m with 36 beams) is missed; a
  narrow obstacle corner pointing at the robot can pass for one;
* the neighbour's centre is estimated at `range + robot_radius` along that beam, in the
  body frame (x forward, y left);
* the path tangent in the body frame is `(cos e, -sin e)` with `e = theta - phi` the
  observed heading error; it is the one heading every robot can agree on without talking.

Every function works on rows `(N, ...)` of torch tensors; `flockzoo.baselines._arrays`
maps numpy and batched inputs onto them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from flockzoo.config import FlockConfig
from flockzoo.task import ObservationLayout


@dataclass(frozen=True)
class Sensing:
    """The sensor facts a controller needs to turn normalized observations into metres.

    These are properties of the robot, not tuning knobs: build them from the env's config with
    `from_config` so a controller reads the scan the env produced.
    """

    beams: int = 36
    """LiDAR beams, evenly spaced over 360 degrees; beam 0 along the heading, counter-clockwise."""
    range_min: float = 0.12
    """Shortest range [m]; observations are ranges / `range_max`."""
    range_max: float = 3.5
    """Longest range [m]: a beam at this range hit nothing."""
    robot_radius: float = 0.105
    """Body radius of the other robots [m], the size of a neighbour's LiDAR blob."""
    cruise_speed: float = 0.11
    """The robot's own wild-motion cruise speed [m/s] (what a zero action drives at)."""
    max_speed: float = 0.22
    """The robot's own speed limit v_max [m/s]: actions are in units of it."""
    lookahead: bool = False
    """The observation ends in the lookahead direction (`FlockConfig.path_lookahead` > 0,
    [`flockzoo.task`][flockzoo.task]); the controllers here do not read it, but they must
    know the observation's length."""

    def __post_init__(self) -> None:
        if not isinstance(self.beams, int) or self.beams < 3:
            raise ValueError(f"beams must be an int >= 3, got {self.beams!r}")
        if not 0 <= self.range_min < self.range_max:
            raise ValueError(
                f"need 0 <= range_min < range_max, got {self.range_min}, {self.range_max}"
            )
        if self.robot_radius <= 0:
            raise ValueError(f"robot_radius must be positive, got {self.robot_radius}")
        if not isinstance(self.lookahead, bool):
            raise ValueError(f"lookahead must be a bool, got {self.lookahead!r}")
        if not 0 <= self.cruise_speed <= self.max_speed or self.max_speed <= 0:
            raise ValueError(
                f"need 0 <= cruise_speed <= max_speed and max_speed > 0, got "
                f"{self.cruise_speed}, {self.max_speed}"
            )

    @classmethod
    def from_config(cls, config: FlockConfig) -> Sensing:
        return cls(
            beams=config.lidar_beams,
            range_min=config.lidar_range_min,
            range_max=config.lidar_range_max,
            robot_radius=config.robot_radius,
            cruise_speed=config.cruise_speed,
            max_speed=config.max_linear_speed,
            lookahead=config.path_lookahead > 0,
        )

    @property
    def layout(self) -> ObservationLayout:
        return ObservationLayout(self.beams, self.lookahead)


SensingLike = Sensing | FlockConfig | ObservationLayout | None
"""Anything a controller accepts for its sensor facts. An
[`ObservationLayout`][flockzoo.task.ObservationLayout] (the signature of
[`flockzoo.baselines.POLICIES`][flockzoo.baselines.POLICIES]) gives only the beam count: the other
facts take the TurtleBot3 / LDS-01 defaults. `None` is the default sensor."""


def as_sensing(spec: SensingLike) -> Sensing:
    """Normalize a [`SensingLike`][flockzoo.baselines.perception.SensingLike] to
    [`Sensing`][flockzoo.baselines.Sensing]."""
    if spec is None:
        return Sensing()
    if isinstance(spec, Sensing):
        return spec
    if isinstance(spec, FlockConfig):
        return Sensing.from_config(spec)
    if isinstance(spec, ObservationLayout):
        return Sensing(beams=spec.beams, lookahead=spec.lookahead)
    raise TypeError(
        f"expected Sensing, FlockConfig or ObservationLayout, got {type(spec).__name__}"
    )


def beam_directions(beams: int, like: torch.Tensor) -> torch.Tensor:
    """(beams, 2) unit vectors of the beams in the body frame, `like`'s dtype and device."""
    angle = torch.arange(beams, dtype=torch.float64) * (2.0 * math.pi / beams)
    return torch.stack((angle.cos(), angle.sin()), dim=-1).to(like)


def ranges(rows: torch.Tensor, sensing: Sensing) -> torch.Tensor:
    """(N, beams) LiDAR ranges [m] from observation rows (N, D)."""
    return rows[:, sensing.layout.lidar] * sensing.range_max


def path_tangent(rows: torch.Tensor, sensing: Sensing) -> torch.Tensor:
    """(N, 2) unit path direction in the body frame: `(cos e, -sin e)`, e = heading error."""
    layout = sensing.layout
    return torch.cat((rows[:, layout.heading_error_cos], -rows[:, layout.heading_error_sin]), -1)


def lookahead_direction(rows: torch.Tensor, sensing: Sensing) -> torch.Tensor:
    """(N, 2) unit direction of the path ahead in the body frame, `(cos l, -sin l)` with
    l = theta - psi the observed lookahead error (the observation must carry it)."""
    layout = sensing.layout
    return torch.cat((rows[:, layout.lookahead_cos], -rows[:, layout.lookahead_sin]), -1)


def _max_half_width(sensing: Sensing) -> int:
    """Beams on each side a neighbour's blob can span at the closest possible range."""
    rho = sensing.robot_radius
    closest = max(2.0 * rho, sensing.range_min + rho)  # centre distance of a touching robot
    delta = 2.0 * math.pi / sensing.beams
    return max(1, min(sensing.beams // 2, math.ceil(math.asin(rho / closest) / delta + 0.5)))


def neighbour_mask(r: torch.Tensor, sensing: Sensing, jump: float) -> torch.Tensor:
    """(N, beams) bool: the beams taken as neighbour returns (module docstring), r (N, beams) [m].

    A beam at offset j from the blob's nearest beam lies off a disc of centre distance c once
    `j * delta - delta / 2 >= asin(rho / c)`; so the blob must end, with a rise of more than
    `jump` metres, within `w = ceil(asin(rho / c) / delta + 1/2)` beams on each side.
    """
    rho = sensing.robot_radius
    delta = 2.0 * math.pi / sensing.beams
    hit = r < sensing.range_max * (1.0 - 1e-4)
    local_min = (r <= r.roll(1, -1)) & (r < r.roll(-1, -1))  # strict on one side: one per blob
    half_width = torch.ceil(torch.asin((rho / (r + rho)).clamp(max=1.0)) / delta + 0.5)
    rises_left = torch.zeros_like(hit)
    rises_right = torch.zeros_like(hit)
    for j in range(1, _max_half_width(sensing) + 1):
        within = half_width >= j
        rises_left |= within & (r.roll(j, -1) > r + jump)
        rises_right |= within & (r.roll(-j, -1) > r + jump)
    return hit & local_min & rises_left & rises_right


def neighbour_points(r: torch.Tensor, sensing: Sensing) -> torch.Tensor:
    """(N, beams, 2) estimated neighbour centres in the body frame [m] if each beam were one."""
    return (r + sensing.robot_radius).unsqueeze(-1) * beam_directions(sensing.beams, r)


def neighbour_centroid(
    r: torch.Tensor, sensing: Sensing, radius: float, jump: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Centroid (N, 2) [m, body frame] and count (N,) of neighbours within `radius` [m].

    The centroid is 0 where no neighbour is seen.
    """
    points = neighbour_points(r, sensing)  # (N, beams, 2)
    near = neighbour_mask(r, sensing, jump) & (r + sensing.robot_radius <= radius)
    weight = near.to(r.dtype)  # (N, beams)
    count = weight.sum(-1)  # (N,)
    total = (weight.unsqueeze(-1) * points).sum(-2)  # (N, 2)
    return total / count.clamp(min=1.0).unsqueeze(-1), count


def repulsion(r: torch.Tensor, sensing: Sensing, radius: float) -> torch.Tensor:
    """(N, 2) push away from every return closer than `radius` [m] (robots, walls, obstacles).

    Each beam with range d < radius adds `(1 - d / radius)` times the unit vector pointing
    back from it; the sum grows with how close and how wide the threat is.
    """
    weight = (1.0 - r / radius).clamp(min=0.0)  # (N, beams)
    return -(weight.unsqueeze(-1) * beam_directions(sensing.beams, r)).sum(-2)


def clip_norm(v: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Scale each row of v (N, 2) down to norm <= `max_norm`, then clip to the action box."""
    norm = v.norm(dim=-1, keepdim=True)
    scale = (max_norm / norm.clamp(min=1e-12)).clamp(max=1.0)
    return (v * scale).clamp(-1.0, 1.0)
