"""One control step of B worlds of n robots: controller, neighbour law, wild-motion contacts.

The same algorithm exists three times, on purpose (the tests compare them):

* :func:`step_reference` — plain Python loops over numpy arrays; slow and obviously correct.
* :func:`step_torch` — vectorized torch over the batch; any device (the CUDA path).
* ``step_numba`` in :mod:`flockzoo.sim._dynamics_kernels` — compiled loops, the fast CPU path.

Algorithm, per world and robot i (positions p [m], heading theta [rad], action a in [-1, 1]^2):

1. Neighbour law: over the other robots j closer than ``neighbour_range``,
   ``g_i = k * mean_j (d_ij - d0) * (p_j - p_i) / d_ij`` — too close pushes away, too far
   pulls closer, proportionally to the distance error (the paper's linear law).
2. Desired body-frame velocity ``d = (s + v_max a_x, v_max a_y) + R(-theta_i) g_i`` where ``s``
   is the wild-motion cruise speed. A zero action leaves pure wild motion + the neighbour law.
3. Differential-drive controller: heading error ``e = atan2(d_y, d_x)``,
   ``omega = clip(heading_gain * e, +-w_max)``, ``v = clip(|d| max(cos e, 0), 0, v_max)``:
   turn toward the desired direction and drive forward only as much as it points ahead.
4. Proposed pose: ``theta' = theta + omega dt``, ``p' = p + v dt (cos, sin)(theta + omega dt / 2)``.
5. Wild-motion contacts: a robot whose proposed pose is closer than 2r to another robot's
   (proposed or kept) pose, or closer than r to a wall/obstacle segment, stops: it keeps its
   old position, its speed is zero for this step and its heading becomes the direction pointing
   away from the contact (sum of unit normals) plus ``(u - 0.5) * contact_turn_spread`` with
   ``u`` a uniform sample in [0, 1) supplied by the caller. Stopping a robot can create a new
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
    """The scalars the step needs, unpacked once from a :class:`FlockConfig`."""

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


def wrap_angle_np(x: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-pi, pi)."""
    return (x + math.pi) % (2.0 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------------
# Reference: loops, float64, no cleverness.
# ----------------------------------------------------------------------------------------------


def _closest_on_segment(px: float, py: float, seg: np.ndarray) -> tuple[float, float]:
    x0, y0, x1, y1 = (float(c) for c in seg)
    dx, dy = x1 - x0, y1 - y0
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0.0 else min(1.0, max(0.0, ((px - x0) * dx + (py - y0) * dy) / length2))
    return x0 + t * dx, y0 + t * dy


def step_reference(
    pos: np.ndarray,
    theta: np.ndarray,
    action: np.ndarray,
    u: np.ndarray,
    segments: np.ndarray,
    params: DynamicsParams,
) -> StepArrays:
    """Slow, obviously-correct step (module docstring); numpy in, numpy float64 out."""
    p = params
    n_worlds, n = theta.shape
    out_pos = np.array(pos, dtype=np.float64)
    out_theta = np.zeros((n_worlds, n))
    out_v = np.zeros((n_worlds, n))
    out_w = np.zeros((n_worlds, n))
    robot_contact = np.zeros((n_worlds, n), dtype=bool)
    wall_contact = np.zeros((n_worlds, n), dtype=bool)
    for b in range(n_worlds):
        proposed = np.zeros((n, 2))
        new_theta = np.zeros(n)
        for i in range(n):
            xi, yi, th = float(pos[b, i, 0]), float(pos[b, i, 1]), float(theta[b, i])
            gx = gy = 0.0
            count = 0
            for j in range(n):
                if j == i:
                    continue
                dx, dy = float(pos[b, j, 0]) - xi, float(pos[b, j, 1]) - yi
                d = math.hypot(dx, dy)
                if 0.0 < d < p.neighbour_range:
                    gx += (d - p.neighbour_spacing) * dx / d
                    gy += (d - p.neighbour_spacing) * dy / d
                    count += 1
            if count:
                gx, gy = p.neighbour_gain * gx / count, p.neighbour_gain * gy / count
            c, s = math.cos(th), math.sin(th)
            dbx = p.cruise_speed + p.max_speed * float(action[b, i, 0]) + c * gx + s * gy
            dby = p.max_speed * float(action[b, i, 1]) - s * gx + c * gy
            err = math.atan2(dby, dbx)
            w = min(p.max_turn, max(-p.max_turn, p.heading_gain * err))
            v = min(p.max_speed, max(0.0, math.hypot(dbx, dby) * max(math.cos(err), 0.0)))
            mid = th + 0.5 * w * p.dt
            proposed[i] = (xi + v * p.dt * math.cos(mid), yi + v * p.dt * math.sin(mid))
            new_theta[i] = th + w * p.dt
            out_v[b, i], out_w[b, i] = v, w

        normal = np.zeros((n, 2))
        for i in range(n):
            for seg in segments:
                cx, cy = _closest_on_segment(proposed[i, 0], proposed[i, 1], seg)
                dx, dy = proposed[i, 0] - cx, proposed[i, 1] - cy
                d = math.hypot(dx, dy)
                if d < p.radius:
                    wall_contact[b, i] = True
                    if d > 0.0:
                        normal[i] += (dx / d, dy / d)
        stopped = wall_contact[b].copy()
        current = np.where(stopped[:, None], pos[b], proposed)
        first_round = True
        while True:
            added = []
            for i in range(n):
                if stopped[i] and not first_round:
                    continue
                for j in range(n):
                    if j == i:
                        continue
                    dx, dy = proposed[i, 0] - current[j, 0], proposed[i, 1] - current[j, 1]
                    d = math.hypot(dx, dy)
                    if d < 2.0 * p.radius:
                        robot_contact[b, i] = True
                        if d > 0.0:
                            normal[i] += (dx / d, dy / d)
                if robot_contact[b, i] and not stopped[i]:
                    added.append(i)
            first_round = False
            if not added:
                break
            for i in added:
                stopped[i] = True
                current[i] = pos[b, i]

        for i in range(n):
            if stopped[i]:
                nx, ny = normal[i]
                away = (
                    math.atan2(ny, nx) if (nx, ny) != (0.0, 0.0) else float(theta[b, i]) + math.pi
                )
                new_theta[i] = away + (float(u[b, i]) - 0.5) * p.turn_spread
                out_v[b, i] = out_w[b, i] = 0.0
        out_pos[b] = current
        out_theta[b] = wrap_angle_np(new_theta)
    return StepArrays(out_pos, out_theta, out_v, out_w, robot_contact, wall_contact)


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
