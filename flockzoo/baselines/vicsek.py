"""Vicsek-style alignment with noise, from what a robot senses.

In the Vicsek model every particle moves at constant speed along the mean heading of its
neighbours plus uniform angular noise of width eta. A robot here sees no headings, so the
neighbour term is built from what the LiDAR gives, and the direction is

    psi = angle(w_path * t + w_nb * c_hat + w_self * (1, 0)) + eta * (U - 1/2)

in the body frame, with t the path tangent (the shared heading, as in
[`flockzoo.baselines.boids`][flockzoo.baselines.boids]), `c_hat` the unit vector to the centroid of
the neighbour returns within `neighbour_radius` (0 when none is seen: this term keeps the group
together, it is cohesion by bearing, not heading averaging), `(1, 0)` the robot's own heading
(inertia), and U ~ Uniform[0, 1) from a seeded generator. The action is `speed * (cos psi,
sin psi)`. There is no separation term: contacts are left to wild motion and the env's
neighbour law, as in the original model.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from flockzoo.baselines._arrays import Array, Generator, as_rows, uniform
from flockzoo.baselines.perception import (
    SensingLike,
    as_sensing,
    neighbour_centroid,
    path_tangent,
    ranges,
)


@dataclass(frozen=True)
class VicsekParams:
    """Every constant of [`vicsek`][flockzoo.baselines.vicsek.vicsek]."""

    speed: float = 1.0
    """Action magnitude (units of v_max), constant as in the Vicsek model."""
    path_weight: float = 1.0
    """Weight of the path tangent in the direction sum."""
    neighbour_weight: float = 0.5
    """Weight of the unit bearing to the neighbours' centroid."""
    inertia: float = 0.0
    """Weight of the robot's own heading: higher turns more slowly."""
    neighbour_radius: float = 1.5
    """Neighbours whose estimated centre is within this [m] count."""
    noise: float = 0.5
    """Width eta [rad] of the uniform angular noise; 0 makes the policy deterministic."""
    neighbour_jump: float = 0.2
    """Rise in range [m] on both sides of a blob for it to count as a robot, not a wall."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not isinstance(value, (int, float)) or value != value:
                raise ValueError(f"VicsekParams.{name} must be a number, got {value!r}")
            if value < 0:
                raise ValueError(f"VicsekParams.{name} must be >= 0, got {value}")
        if self.speed > 1.0:
            raise ValueError(f"VicsekParams.speed must be <= 1, got {self.speed}")
        if self.neighbour_radius <= 0:
            raise ValueError(
                f"VicsekParams.neighbour_radius must be > 0, got {self.neighbour_radius}"
            )


def vicsek(
    obs: Array,
    sensing: SensingLike = None,
    params: VicsekParams | None = None,
    *,
    generator: Generator | None = None,
) -> Array:
    """Vicsek action (..., 2) from observations (..., D), numpy or torch (module docstring).

    `generator` (torch or numpy) draws one noise sample per robot per call; it may be None
    only when `params.noise == 0`.
    """
    p = params or VicsekParams()
    sense = as_sensing(sensing)
    rows, back = as_rows(obs, sense.layout.size)
    r = ranges(rows, sense)  # (N, beams) [m]
    centroid, _ = neighbour_centroid(r, sense, p.neighbour_radius, p.neighbour_jump)
    bearing = centroid / centroid.norm(dim=-1, keepdim=True).clamp(min=1e-9)  # (N, 2), 0 if none
    own = torch.zeros_like(bearing)
    own[:, 0] = 1.0
    direction = (
        p.path_weight * path_tangent(rows, sense) + p.neighbour_weight * bearing + p.inertia * own
    )  # (N, 2)
    psi = torch.atan2(direction[:, 1], direction[:, 0])  # atan2(0, 0) = 0: straight ahead
    if p.noise > 0:
        psi = psi + p.noise * (uniform(rows.shape[0], generator, rows) - 0.5)
    action = p.speed * torch.stack((psi.cos(), psi.sin()), dim=-1)
    return back(action.clamp(-1.0, 1.0))
