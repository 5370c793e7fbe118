"""Reynolds boids from a robot's own LiDAR scan: separation, cohesion, alignment, path.

The action is a desired body-frame velocity in units of v_max (`docs/environment.md`: it is
added to the wild-motion cruise velocity, then a differential-drive controller tracks it). It
is the weighted sum of four steering vectors, scaled down to norm `max_action`:

* **separation** `sum_k (1 - d_k / R_sep)_+ * (-u_k)` over every beam k closer than
  `separation_radius` (robots, walls and obstacles alike: the LiDAR does not tell them apart,
  and a robot should keep off all of them);
* **cohesion** `c / R_coh`: the centroid c of the neighbour returns within
  `cohesion_radius` ([`flockzoo.baselines.perception`][flockzoo.baselines.perception]), so its size
  is at most about 1;
* **alignment**: classical boids match the neighbours' mean velocity, which a robot here
  cannot observe (wild motion exchanges no headings and one LiDAR scan shows no motion).
  The stand-in is the one heading all robots can agree on without communication, the local
  path tangent t, weighted by the share of the group in view, `m / (m + 1)` for m
  neighbours: a robot in a group turns to the common heading, a lone robot feels nothing.
  Read it as "consensus where there is a group", not as true velocity matching;
* **path** `t`: always on, so the flock makes progress toward the goal.

With `lookahead_weight` w > 0 (the env's `path_lookahead` on) the alignment and path terms
use `(1 - w) t + w l`, normalized, in place of t: l is the direction of the path from the
robot's nearest path point to the point `path_lookahead` metres further on
([`flockzoo.task`][flockzoo.task]), so the flock turns into a bend before it reaches it and cuts
its inside. Beyond classical boids; 0 keeps them.

With every weight but `path_weight` at 0 this is
[`path_follower`][flockzoo.baselines.path_follower].
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass

from flockzoo.baselines._arrays import Array, as_rows
from flockzoo.baselines.perception import (
    SensingLike,
    as_sensing,
    clip_norm,
    lookahead_direction,
    neighbour_centroid,
    path_tangent,
    ranges,
    repulsion,
)


@dataclass(frozen=True)
class BoidsParams:
    """Every weight and radius of [`boids`][flockzoo.baselines.boids.boids] (the hand-tuning surface
    of the baseline)."""

    separation_weight: float = 1.0
    """Gain of the push away from close returns (units of v_max per unit of summed threat)."""
    separation_radius: float = 0.3
    """Returns closer than this [m, surface distance] push the robot away."""
    cohesion_weight: float = 0.5
    """Gain of the pull toward the neighbours' centroid (units of v_max at `cohesion_radius`)."""
    cohesion_radius: float = 1.5
    """Neighbours whose estimated centre is within this [m] count for cohesion and alignment."""
    alignment_weight: float = 0.5
    """Gain of the turn to the path tangent, scaled by the share of the group in view."""
    path_weight: float = 1.0
    """Gain of the always-on pull along the path tangent (units of v_max)."""
    neighbour_jump: float = 0.2
    """Rise in range [m] on both sides of a blob for it to count as a robot, not a wall."""
    max_action: float = 1.0
    """Norm cap of the action (1 = full speed on top of the cruise velocity)."""
    lookahead_weight: float = 0.0
    """Share in [0, 1] of the lookahead direction in the path and alignment terms (module
    docstring); > 0 needs an observation with the lookahead direction."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not isinstance(value, (int, float)) or value != value:
                raise ValueError(f"BoidsParams.{name} must be a number, got {value!r}")
            if value < 0:
                raise ValueError(f"BoidsParams.{name} must be >= 0, got {value}")
        for name in ("separation_radius", "cohesion_radius", "max_action"):
            if getattr(self, name) <= 0:
                raise ValueError(f"BoidsParams.{name} must be > 0, got {getattr(self, name)}")
        if self.lookahead_weight > 1:
            raise ValueError(
                f"BoidsParams.lookahead_weight must be in [0, 1], got {self.lookahead_weight}"
            )


def boids(obs: Array, sensing: SensingLike = None, params: BoidsParams | None = None) -> Array:
    """Boids action (..., 2) from observations (..., D), numpy or torch (module docstring)."""
    p = params or BoidsParams()
    sense = as_sensing(sensing)
    rows, back = as_rows(obs, sense.layout.size)
    r = ranges(rows, sense)  # (N, beams) [m]
    tangent = path_tangent(rows, sense)  # (N, 2)
    if p.lookahead_weight > 0:
        if not sense.lookahead:
            raise ValueError(
                "BoidsParams.lookahead_weight > 0 needs the lookahead direction in the "
                "observation: set the env's path_lookahead (and build the controller's "
                "sensing from that config)"
            )
        blend = (1 - p.lookahead_weight) * tangent + p.lookahead_weight * lookahead_direction(
            rows, sense
        )
        tangent = blend / blend.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    centroid, count = neighbour_centroid(r, sense, p.cohesion_radius, p.neighbour_jump)
    share = (count / (count + 1.0)).unsqueeze(-1)  # (N, 1)
    steer = (
        p.separation_weight * repulsion(r, sense, p.separation_radius)
        + p.cohesion_weight * centroid / p.cohesion_radius
        + p.alignment_weight * share * tangent
        + p.path_weight * tangent
    )  # (N, 2)
    return back(clip_norm(steer, p.max_action))


TUNED_BOIDS = BoidsParams(
    separation_weight=0.44629203669749373,
    separation_radius=0.5863144069114775,
    cohesion_weight=1.334903333580781,
    cohesion_radius=2.5559345688576762,
    alignment_weight=0.7199818857117483,
    path_weight=0.6566526093687817,
)
"""The best-overall hand-tuned setting (`c017` of the tuning study in `docs/results.md`: the
lowest mean time-plus-contacts cost over 12 scenario x size cases, then confirmed on fresh
seeds). It is the baseline a learned flock has to beat, and the base controller of the
`residual` actor ([`flockzoo.nets.residual`][flockzoo.nets.residual])."""

LOOKAHEAD_BOIDS = dataclasses.replace(TUNED_BOIDS, lookahead_weight=0.5)
"""[`TUNED_BOIDS`][flockzoo.baselines.TUNED_BOIDS] steering half by the direction of the path
ahead (`lookahead_weight` 0.5; run it with the env's `path_lookahead`, 4 m in
`docs/results.md`). Not tuned: the weight is the better of the two probed there (0.5 and 1.0),
and the other fields are the tuned ones."""
