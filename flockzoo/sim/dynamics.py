"""One control step of B worlds of n robots: controller, neighbour law, wild-motion contacts.

The same algorithm exists twice in the package, on purpose, and a third time in the tests:

* `step_torch` — vectorized torch over the batch; any device (the CUDA path).
* `step_numba` in `flockzoo.sim._dynamics_kernels` — compiled loops, the fast CPU path.
* `step_reference` in `tests/sim/dynamics_oracle.py` — plain Python loops over numpy arrays,
  slow and obviously correct: the oracle both are tested against (it is no simulation
  backend).

Algorithm, per world and robot i (positions p [m], heading theta [rad], action a in [-1, 1]^2):

1. Neighbour law: over the other robots j closer than `neighbour_range`,
   `g_i = k * mean_j (d_ij - d0) * (p_j - p_i) / d_ij` — too close pushes away, too far
   pulls closer, proportionally to the distance error (the paper's linear law).
2. Desired body-frame velocity `d = (s + v_max a_x, v_max a_y) + R(-theta_i) g_i` where `s`
   is the wild-motion cruise speed. A zero action leaves pure wild motion + the neighbour law.
3. Differential-drive controller: heading error `e = atan2(d_y, d_x)`,
   `omega = clip(heading_gain * e, +-w_max)`, `v = clip(|d| max(cos e, 0), 0, v_max)`:
   turn toward the desired direction and drive forward only as much as it points ahead.
4. Proposed pose: `theta' = theta + omega dt`, `p' = p + v dt (cos, sin)(theta + omega dt / 2)`.
5. Wild-motion contacts: a robot whose proposed pose is closer than 2r to another robot's
   (proposed or kept) pose, or closer than r to a wall/obstacle segment, stops: it keeps its
   old position, its speed is zero for this step and its heading becomes the direction pointing
   away from the contact (sum of unit normals) plus `(u - 0.5) * contact_turn_spread` with
   `u` a uniform sample in [0, 1) supplied by the caller. Stopping a robot can create a new
   contact with a robot that moved into the spot it failed to leave, so the test repeats,
   against the updated positions, until no robot is added. The set of stopped robots only
   grows, and old positions never overlap, so the loop ends and robots never end a step
   overlapping each other, a wall or an obstacle.

Shapes (batch first): pos (B, n, 2), theta (B, n), action (B, n, 2), u (B, n),
segments (S, 4) rows [x0, y0, x1, y1] shared by all worlds.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from flockzoo.config import FlockConfig


class DynamicsParams(NamedTuple):
    """The scalars the step needs, unpacked once from a
    [`FlockConfig`][flockzoo.config.FlockConfig]."""

    radius: float
    max_speed: float
    max_turn: float
    dt: float
    cruise_speed: float
    heading_gain: float
    neighbour_range: float
    neighbour_spacing: float
    neighbour_gain: float
    turn_spread: float

    @classmethod
    def from_config(cls, config: FlockConfig) -> DynamicsParams:
        return cls(
            radius=config.robot_radius,
            max_speed=config.max_linear_speed,
            max_turn=config.max_angular_speed,
            dt=config.dt,
            cruise_speed=config.cruise_speed,
            heading_gain=config.heading_gain,
            neighbour_range=config.neighbour_range,
            neighbour_spacing=config.neighbour_spacing,
            neighbour_gain=config.neighbour_gain,
            turn_spread=config.contact_turn_spread,
        )


class StepResult(NamedTuple):
    """End-of-step state of B worlds of n robots, as tensors: what `step_torch` returns
    (the numpy steps return the same fields as `StepArrays`)."""

    pos: torch.Tensor
    """(B, n, 2) positions [m] at the end of the step (a stopped robot keeps its old one)."""
    theta: torch.Tensor
    """(B, n) headings [rad], wrapped to [-pi, pi)."""
    v: torch.Tensor
    """(B, n) linear speed actually driven [m/s] (0 for a robot stopped by a contact)."""
    omega: torch.Tensor
    """(B, n) angular speed actually driven [rad/s]."""
    robot_contact: torch.Tensor
    """(B, n) bool: the robot touched another robot this step."""
    wall_contact: torch.Tensor
    """(B, n) bool: the robot touched a wall or obstacle segment this step."""


class StepArrays(NamedTuple):
    """`StepResult` as numpy arrays, the same fields and shapes: what `step_reference`
    (float64) and the compiled `step_numba` (the input dtype) return."""

    pos: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    robot_contact: np.ndarray
    wall_contact: np.ndarray


# ----------------------------------------------------------------------------------------------
# Vectorized torch: any device.
# ----------------------------------------------------------------------------------------------


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Wrap radians to [-pi, pi)."""
    return torch.remainder(x + math.pi, 2.0 * math.pi) - math.pi


def segment_offsets(points: torch.Tensor, segments: torch.Tensor) -> torch.Tensor:
    """Vectors from the closest point of every segment to every point.

    points (..., 2), segments (S, 4) -> (..., S, 2).
    """
    a = segments[:, :2]
    ab = segments[:, 2:] - a  # (S, 2)
    length2 = (ab * ab).sum(-1).clamp_min(torch.finfo(points.dtype).tiny)
    ap = points.unsqueeze(-2) - a  # (..., S, 2)
    t = ((ap * ab).sum(-1) / length2).clamp(0.0, 1.0)
    return ap - t.unsqueeze(-1) * ab


def _unit(vectors: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    return vectors / dist.clamp_min(torch.finfo(vectors.dtype).tiny).unsqueeze(-1)


def step_torch(
    pos: torch.Tensor,
    theta: torch.Tensor,
    action: torch.Tensor,
    u: torch.Tensor,
    segments: torch.Tensor,
    params: DynamicsParams,
) -> StepResult:
    """Vectorized step over all worlds and robots (module docstring); tensors in and out."""
    p = params
    n_worlds, n = theta.shape
    assert pos.shape == (n_worlds, n, 2) and action.shape == (n_worlds, n, 2)
    assert u.shape == (n_worlds, n) and segments.ndim == 2 and segments.shape[1] == 4
    eye = torch.eye(n, dtype=torch.bool, device=pos.device)

    # 1. neighbour law; rel[b, i, j] = p_j - p_i
    rel = pos.unsqueeze(1) - pos.unsqueeze(2)  # (B, n, n, 2)
    dist = rel.norm(dim=-1)  # (B, n, n)
    near = (dist < p.neighbour_range) & (dist > 0) & ~eye
    weight = torch.where(near, (dist - p.neighbour_spacing) / dist.clamp_min(1e-12), 0.0)
    count = near.sum(-1).clamp_min(1).to(pos.dtype)  # (B, n)
    g = p.neighbour_gain * (weight.unsqueeze(-1) * rel).sum(2) / count.unsqueeze(-1)  # (B, n, 2)

    # 2-3. desired body-frame velocity and differential-drive controller
    c, s = torch.cos(theta), torch.sin(theta)
    dbx = p.cruise_speed + p.max_speed * action[..., 0] + c * g[..., 0] + s * g[..., 1]
    dby = p.max_speed * action[..., 1] - s * g[..., 0] + c * g[..., 1]
    err = torch.atan2(dby, dbx)
    omega = (p.heading_gain * err).clamp(-p.max_turn, p.max_turn)
    v = (torch.hypot(dbx, dby) * torch.cos(err).clamp_min(0.0)).clamp(0.0, p.max_speed)

    # 4. proposed pose
    mid = theta + 0.5 * omega * p.dt
    proposed = pos + (v * p.dt).unsqueeze(-1) * torch.stack((torch.cos(mid), torch.sin(mid)), -1)
    new_theta = theta + omega * p.dt

    # 5. contacts: walls depend only on the proposed pose
    normal = torch.zeros_like(pos)
    if segments.shape[0]:
        off = segment_offsets(proposed, segments)  # (B, n, S, 2)
        wdist = off.norm(dim=-1)
        hit = wdist < p.radius
        wall_contact = hit.any(-1)
        normal = normal + (_unit(off, wdist) * hit.unsqueeze(-1)).sum(2)
    else:
        wall_contact = torch.zeros_like(theta, dtype=torch.bool)
    stopped = wall_contact.clone()
    robot_contact = torch.zeros_like(wall_contact)
    current = torch.where(stopped.unsqueeze(-1), pos, proposed)
    tested = torch.zeros_like(wall_contact)  # robots whose contact normal is accumulated
    for _ in range(n + 1):
        # every robot is tested in the first round; later rounds test only moving robots
        candidates = ~tested | ~stopped
        off = proposed.unsqueeze(2) - current.unsqueeze(1)  # (B, i, j, 2) = p'_i - q_j
        rdist = off.norm(dim=-1)
        hit = (rdist < 2.0 * p.radius) & ~eye & candidates.unsqueeze(-1)
        hit_any = hit.any(-1)
        robot_contact = robot_contact | hit_any
        normal = normal + (_unit(off, rdist) * hit.unsqueeze(-1)).sum(2)
        tested = torch.ones_like(tested)
        added = hit_any & ~stopped
        if not bool(added.any()):
            break
        stopped = stopped | added
        current = torch.where(stopped.unsqueeze(-1), pos, proposed)

    zero_normal = (normal == 0).all(-1)
    away = torch.where(zero_normal, theta + math.pi, torch.atan2(normal[..., 1], normal[..., 0]))
    bounced = away + (u - 0.5) * p.turn_spread
    new_theta = wrap_angle(torch.where(stopped, bounced, new_theta))
    zero = torch.zeros_like(v)
    v = torch.where(stopped, zero, v)
    omega = torch.where(stopped, zero, omega)
    return StepResult(current, new_theta, v, omega, robot_contact, wall_contact)
