"""The oracle of the control step: plain Python loops, float64, no cleverness.

The algorithm is the one `flockzoo.sim.dynamics` documents (neighbour law, differential-drive
controller, wild-motion contacts repeated until no robot is added). The package's two
implementations (`step_torch`, and `step_numba` in `flockzoo.sim._dynamics_kernels`) are
tested against this one; it lives with the tests because nothing in the package runs it.
"""

from __future__ import annotations

import math

import numpy as np

from flockzoo.sim.dynamics import DynamicsParams, StepArrays


def wrap_angle_np(x: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-pi, pi)."""
    return (x + math.pi) % (2.0 * math.pi) - math.pi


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
    """Slow, obviously-correct step (`flockzoo.sim.dynamics` docstring); numpy in, numpy
    float64 out."""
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
