"""Compiled CPU version of flock_v1's task step: observation, reward, metrics, episode flags.

The torch code (`BatchedFlock._finish_torch_v1`,
[`flockzoo.task.reward_v1`][flockzoo.task.reward_v1], [`flockzoo.metrics`][flockzoo.metrics],
`flockzoo.sim.field.sample_torch`) is the definition
and the CUDA path; this kernel does the same arithmetic in one compiled loop (see
`flockzoo.sim._task_kernels` for why) and the tests check that both give the same numbers.
The field is read with `flockzoo.sim.field.sample_point`, the path only for the optional
lookahead values. Output `info` columns follow
[`flockzoo.batched.INFO_KEYS_V1`][flockzoo.batched.INFO_KEYS_V1].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numba as nb
import numpy as np

from flockzoo.metrics import hull_areas_and_min_distances
from flockzoo.sim._parallel import named_copy, parallel_threads
from flockzoo.sim._task_kernels import (
    ALIGNMENT,
    COHESION,
    GOAL_REACHED,
    GROUP_AREA,
    MIN_DISTANCE,
    N_INFO,
    PARALLEL_MIN_ROBOTS,
    POLARIZATION,
    PROGRESS,
    ROBOT_COLLISIONS,
    TIME,
    TRAVELLED,
    WALL_COLLISIONS,
)
from flockzoo.sim.field import sample_point
from flockzoo.sim.path import point_at_arc, project_points
from flockzoo.task import LOOKAHEAD_MIN_DISTANCE

if TYPE_CHECKING:
    from flockzoo.config import FlockConfig

# the columns flock_v1 adds after flock_v0's (flockzoo.batched.INFO_KEYS_V1)
ARRIVED_FRACTION, CONTACT_EVENTS, DISTANCE_TO_GOAL, TIME_BOUND = (
    N_INFO,
    N_INFO + 1,
    N_INFO + 2,
    N_INFO + 3,
)
N_INFO_V1 = N_INFO + 4

_TINY = 1e-9  # flockzoo.batched._FIELD_TINY


class FieldTaskParams(NamedTuple):
    """The scalars the flock_v1 kernel reads, by name (see `_task_kernels.TaskParams`)."""

    range_min: float
    range_max: float
    v_max: float
    w_max: float
    r0: float
    alpha: float
    beta: float
    r_max: float
    eps: float
    per_agent: bool
    dt: float
    max_cycles: int
    goal_x: float
    goal_y: float
    goal_radius: float
    needed: int
    path_length: float
    contact_weight: float
    speed_weight: float
    lookahead: float

    @classmethod
    def from_config(
        cls,
        config: FlockConfig,
        goal: Sequence[float],
        goal_radius: float,
        needed: int,
        path_length: float,
    ) -> FieldTaskParams:
        """The parameters of a core with `config` on a map with this goal point and radius
        [m], `needed` robots in the goal region for success, and its path's length [m]."""
        c = config
        return cls(
            range_min=float(c.lidar_range_min),
            range_max=float(c.lidar_range_max),
            v_max=float(c.max_linear_speed),
            w_max=float(c.max_angular_speed),
            r0=float(c.reward_r0),
            alpha=float(c.reward_alpha),
            beta=float(c.reward_beta),
            r_max=float(c.reward_max),
            eps=float(c.reward_eps),
            per_agent=bool(c.per_agent_reward),
            dt=float(c.dt),
            max_cycles=int(c.max_cycles),
            goal_x=float(goal[0]),
            goal_y=float(goal[1]),
            goal_radius=float(goal_radius),
            needed=int(needed),
            path_length=float(path_length),
            contact_weight=float(c.reward_contact),
            speed_weight=float(c.reward_speed),
            lookahead=float(c.path_lookahead),
        )


@nb.njit(cache=True, nogil=True)
def _task_worlds(
    first,
    last,
    pos,
    prev_pos,
    theta,
    v,
    omega,
    ranges,
    action,
    robot_contact,
    wall_contact,
    steps,
    travelled,
    goal_reached,
    field_distance,
    in_contact,
    start_distance,
    time_bound,
    path_seg,
    path_tangent,
    path_seg_len,
    path_start_len,
    grid_distance,
    grid_dir_x,
    grid_dir_y,
    grid_params,
    prm_values,
    obs,
    reward,
    info,
    terminated,
    truncated,
):
    """One flock_v1 task step for worlds first..last-1, every output written in place.

    Inputs as `flockzoo.sim._task_kernels._task_worlds` takes them, with flock_v1's persistent
    state instead of the centroid arc: field_distance (B, n) D after the previous step,
    in_contact (B, n) bool, start_distance (B,) mean D at reset, time_bound (B,) [s]
    (field_distance and in_contact are updated); the field's grids (H, W) and params (4,);
    prm_values `tuple(FieldTaskParams)`. info is (B, N_INFO_V1).
    """
    prm = FieldTaskParams(*prm_values)
    range_min = prm.range_min
    range_max = prm.range_max
    v_max = prm.v_max
    w_max = prm.w_max
    r0 = prm.r0
    alpha = prm.alpha
    beta = prm.beta
    r_max = prm.r_max
    eps = prm.eps
    per_agent = prm.per_agent
    dt = prm.dt
    max_cycles = prm.max_cycles
    goal_x = prm.goal_x
    goal_y = prm.goal_y
    goal_radius = prm.goal_radius
    needed = prm.needed
    path_length = prm.path_length
    contact_weight = prm.contact_weight
    speed_weight = prm.speed_weight
    lookahead = prm.lookahead
    cap = r_max - speed_weight
    span = r_max - r0
    step_length = v_max * dt
    n = theta.shape[1]
    beams = ranges.shape[2]
    angle = np.empty(n, dtype=pos.dtype)
    arc = np.empty(n, dtype=pos.dtype)
    points = np.empty((n, 2), dtype=pos.dtype)
    for b in range(first, last):
        cx = 0.0
        cy = 0.0
        for i in range(n):
            cx += pos[b, i, 0]
            cy += pos[b, i, 1]
        cx /= n
        cy /= n
        if lookahead > 0.0:
            for i in range(n):
                points[i, 0] = pos[b, i, 0]
                points[i, 1] = pos[b, i, 1]
            project_points(points, path_seg, path_tangent, path_seg_len, path_start_len, angle, arc)

        align_sum = 0.0
        act_sum = 0.0
        progress_sum = 0.0
        events = 0
        inside = 0
        distance_sum = 0.0
        hx = 0.0
        hy = 0.0
        spread = 0.0
        robots_hit = 0
        walls_hit = 0
        moved = 0.0
        for i in range(n):
            th = theta[b, i]
            px = pos[b, i, 0]
            py = pos[b, i, 1]
            d_i, ux, uy = sample_point(grid_distance, grid_dir_x, grid_dir_y, grid_params, px, py)
            for k in range(beams):
                r = min(max(ranges[b, i, k], range_min), range_max)
                obs[b, i, k] = r / range_max
            # theta - phi from phi's unit vector (ux, uy): no atan2, one sin/cos pair of theta
            cos_th = math.cos(th)
            sin_th = math.sin(th)
            cos_err = cos_th * ux + sin_th * uy
            sin_err = sin_th * ux - cos_th * uy
            obs[b, i, beams] = v[b, i] / v_max
            obs[b, i, beams + 1] = omega[b, i] / w_max
            obs[b, i, beams + 2] = sin_err
            obs[b, i, beams + 3] = cos_err
            if lookahead > 0.0:
                phi = math.atan2(uy, ux)
                ax, ay = point_at_arc(arc[i] + lookahead, path_seg, path_seg_len, path_start_len)
                qx, qy = point_at_arc(arc[i], path_seg, path_seg_len, path_start_len)
                ax -= qx
                ay -= qy
                psi = angle[i]
                if math.sqrt(ax * ax + ay * ay) >= LOOKAHEAD_MIN_DISTANCE:
                    psi = math.atan2(ay, ax)
                if arc[i] + lookahead >= path_length:  # the point ahead is the goal: phi
                    psi = phi
                obs[b, i, beams + 4] = math.sin(th - psi)
                obs[b, i, beams + 5] = math.cos(th - psi)
            a_i = cos_err
            m_i = math.sqrt(action[b, i, 0] ** 2 + action[b, i, 1] ** 2)
            p_i = min(max((field_distance[b, i] - d_i) / step_length, -1.0), 1.0)
            touching = robot_contact[b, i] or wall_contact[b, i]
            e_i = touching and not in_contact[b, i]
            field_distance[b, i] = d_i
            in_contact[b, i] = touching
            align_sum += a_i
            act_sum += m_i
            progress_sum += p_i
            events += e_i
            distance_sum += d_i
            if per_agent:
                capped = min(cap, r0 + alpha / (1.0 - a_i + eps) + beta * m_i)
                eq3 = capped + speed_weight * p_i
                reward[b, i] = -dt * (1.0 + (r_max - eq3) / span) - contact_weight * e_i
            if math.sqrt((px - goal_x) ** 2 + (py - goal_y) ** 2) <= goal_radius:
                inside += 1
            hx += cos_th
            hy += sin_th
            spread += math.sqrt((px - cx) ** 2 + (py - cy) ** 2)
            robots_hit += robot_contact[b, i]
            walls_hit += wall_contact[b, i]
            dx = px - prev_pos[b, i, 0]
            dy = py - prev_pos[b, i, 1]
            travelled[b, i] += math.sqrt(dx * dx + dy * dy)
            moved += travelled[b, i]
        alignment = align_sum / n
        if not per_agent:
            capped = min(cap, r0 + alpha / (1.0 - alignment + eps) + beta * act_sum / n)
            eq3 = capped + speed_weight * progress_sum / n
            team = -dt * (1.0 + (r_max - eq3) / span) - contact_weight * events / n
            for i in range(n):
                reward[b, i] = team
        arrived = inside >= needed
        goal_reached[b] = goal_reached[b] or arrived
        terminated[b] = arrived
        truncated[b] = steps[b] >= max_cycles and not arrived
        mean_distance = distance_sum / n
        info[b, ALIGNMENT] = alignment
        info[b, POLARIZATION] = math.sqrt(hx * hx + hy * hy) / n
        info[b, COHESION] = spread / n
        info[b, ROBOT_COLLISIONS] = robots_hit
        info[b, WALL_COLLISIONS] = walls_hit
        info[b, PROGRESS] = 1.0 - mean_distance / max(start_distance[b], _TINY)
        info[b, TRAVELLED] = moved / n
        info[b, GOAL_REACHED] = 1.0 if goal_reached[b] else 0.0
        info[b, TIME] = steps[b] * dt
        info[b, ARRIVED_FRACTION] = inside / n
        info[b, CONTACT_EVENTS] = events
        info[b, DISTANCE_TO_GOAL] = mean_distance
        info[b, TIME_BOUND] = time_bound[b]
    points64 = pos[first:last].astype(np.float64)
    areas, closest = hull_areas_and_min_distances(points64)
    for b in range(first, last):
        info[b, GROUP_AREA] = areas[b - first]
        info[b, MIN_DISTANCE] = closest[b - first]


def _task_batch(
    pos,
    prev_pos,
    theta,
    v,
    omega,
    ranges,
    action,
    robot_contact,
    wall_contact,
    steps,
    travelled,
    goal_reached,
    field_distance,
    in_contact,
    start_distance,
    time_bound,
    path_seg,
    path_tangent,
    path_seg_len,
    path_start_len,
    grid_distance,
    grid_dir_x,
    grid_dir_y,
    grid_params,
    prm_values,
    obs,
    reward,
    info,
    terminated,
    truncated,
    n_chunks,
):
    """Every world, in `n_chunks` contiguous chunks (`_task_worlds` each); compiled as a
    serial and as a parallel (prange) loop below."""
    n_worlds = theta.shape[0]
    n_chunks = max(1, min(n_chunks, n_worlds))
    for c in nb.prange(n_chunks):
        _task_worlds(
            c * n_worlds // n_chunks,
            (c + 1) * n_worlds // n_chunks,
            pos,
            prev_pos,
            theta,
            v,
            omega,
            ranges,
            action,
            robot_contact,
            wall_contact,
            steps,
            travelled,
            goal_reached,
            field_distance,
            in_contact,
            start_distance,
            time_bound,
            path_seg,
            path_tangent,
            path_seg_len,
            path_start_len,
            grid_distance,
            grid_dir_x,
            grid_dir_y,
            grid_params,
            prm_values,
            obs,
            reward,
            info,
            terminated,
            truncated,
        )


task_step_serial = nb.njit(cache=True, nogil=True)(named_copy(_task_batch, "task_step_serial"))
task_step_parallel = nb.njit(cache=True, nogil=True, parallel=True)(
    named_copy(_task_batch, "task_step_parallel")
)


def task_step(*arrays: object) -> None:
    """flock_v1's task step of every world (arguments as `_task_worlds` takes them after its
    world range), threaded as `flockzoo.sim._task_kernels.task_step` decides."""
    theta = arrays[2]
    assert isinstance(theta, np.ndarray)
    n_worlds, n = theta.shape
    if n_worlds > 1 and n_worlds * n >= PARALLEL_MIN_ROBOTS:
        threads = parallel_threads()
        if threads > 1:
            task_step_parallel(*arrays, threads)
            return
    task_step_serial(*arrays, 1)
