"""Compiled CPU version of the task step: observation, reward, metrics, episode flags.

Why: after the physics, a step of the task is some forty small tensor operations (path
projection, observation assembly, reward, metrics). On the CPU each torch operation costs
microseconds of overhead, which for one world of nine robots is most of the step. This kernel
does the same arithmetic in one compiled loop. The torch code in [`flockzoo.task`][flockzoo.task],
[`flockzoo.metrics`][flockzoo.metrics] and `flockzoo.sim.path` stays the definition (and the CUDA
path); the tests check that both give the same numbers.

Output `info` columns follow [`flockzoo.batched.INFO_KEYS`][flockzoo.batched.INFO_KEYS]; the hull
area and the minimum distance columns are left to [`flockzoo.metrics`][flockzoo.metrics]' own
kernels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numba as nb
import numpy as np

from flockzoo.metrics import hull_areas_and_min_distances
from flockzoo.sim._parallel import named_copy, parallel_threads
from flockzoo.sim.path import point_at_arc, project_points
from flockzoo.task import LOOKAHEAD_MIN_DISTANCE

if TYPE_CHECKING:
    from flockzoo.config import FlockConfig

# columns of ``info`` (must match flockzoo.batched.INFO_KEYS)
ALIGNMENT, POLARIZATION, COHESION, GROUP_AREA, MIN_DISTANCE = 0, 1, 2, 3, 4
ROBOT_COLLISIONS, WALL_COLLISIONS, PROGRESS, TRAVELLED, GOAL_REACHED, TIME = 5, 6, 7, 8, 9, 10
N_INFO = 11


class TaskParams(NamedTuple):
    """The scalars `task_step` reads, by name (a numba-typed named tuple: a field added
    or reordered here cannot shift the others). Built by `from_config` only."""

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
    path_length: float
    progress_weight: float
    contact_weight: float
    speed_weight: float
    goal_weight: float
    lookahead: float

    @classmethod
    def from_config(
        cls,
        config: FlockConfig,
        goal: Sequence[float],
        goal_radius: float,
        path_length: float,
    ) -> TaskParams:
        """The parameters of a core with `config` on a scenario with this goal point, goal
        radius [m] and reference path length [m] (types fixed, so one compiled signature)."""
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
            path_length=float(path_length),
            progress_weight=float(c.reward_progress),
            contact_weight=float(c.reward_contact),
            speed_weight=float(c.reward_speed),
            goal_weight=float(c.reward_goal),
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
    centroid_arc,
    path_seg,
    path_tangent,
    path_seg_len,
    path_start_len,
    prm_values,
    obs,
    reward,
    info,
    terminated,
    truncated,
):
    """One task step for worlds first..last-1; every output array is written in place.

    pos, prev_pos (B, n, 2); theta, v, omega (B, n); ranges (B, n, beams) [m]; action
    (B, n, 2) clipped; contacts (B, n) bool; steps (B,) int64 after this step; travelled
    (B, n), goal_reached (B,) and centroid_arc (B,) updated in place. prm_values:
    `tuple(params)` of the core's `TaskParams`, rebuilt here from its own field order, so
    fields are read by name (numba unboxes a plain tuple on every call at a fraction of a
    20-field named tuple's cost; docs/performance.md). Outputs: obs (B, n, beams + 4, or + 6
    with the lookahead) float32, reward (B, n), info (B, 11) including the group-area and
    minimum-distance columns (the float64 kernels of `flockzoo.metrics`), terminated /
    truncated (B,) bool.
    """
    prm = TaskParams(*prm_values)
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
    path_length = prm.path_length
    progress_weight = prm.progress_weight
    contact_weight = prm.contact_weight
    speed_weight = prm.speed_weight
    goal_weight = prm.goal_weight
    lookahead = prm.lookahead
    cap = r_max - speed_weight
    n = theta.shape[1]
    beams = ranges.shape[2]
    angle = np.empty(n + 1, dtype=pos.dtype)
    arc = np.empty(n + 1, dtype=pos.dtype)
    points = np.empty((n + 1, 2), dtype=pos.dtype)
    for b in range(first, last):
        cx = 0.0
        cy = 0.0
        for i in range(n):
            cx += pos[b, i, 0]
            cy += pos[b, i, 1]
            points[i, 0] = pos[b, i, 0]
            points[i, 1] = pos[b, i, 1]
        cx /= n
        cy /= n
        points[n, 0] = cx
        points[n, 1] = cy
        project_points(points, path_seg, path_tangent, path_seg_len, path_start_len, angle, arc)

        align_sum = 0.0
        act_sum = 0.0
        speed_sum = 0.0
        hx = 0.0
        hy = 0.0
        spread = 0.0
        robots_hit = 0
        walls_hit = 0
        moved = 0.0
        for i in range(n):
            th = theta[b, i]
            for k in range(beams):
                r = min(max(ranges[b, i, k], range_min), range_max)
                obs[b, i, k] = r / range_max
            err = th - angle[i]
            obs[b, i, beams] = v[b, i] / v_max
            obs[b, i, beams + 1] = omega[b, i] / w_max
            obs[b, i, beams + 2] = math.sin(err)
            obs[b, i, beams + 3] = math.cos(err)
            if lookahead > 0.0:
                ax, ay = point_at_arc(arc[i] + lookahead, path_seg, path_seg_len, path_start_len)
                px, py = point_at_arc(arc[i], path_seg, path_seg_len, path_start_len)
                ax -= px
                ay -= py
                psi = angle[i]  # at the goal: the tangent (task.lookahead_error)
                if math.sqrt(ax * ax + ay * ay) >= LOOKAHEAD_MIN_DISTANCE:
                    psi = math.atan2(ay, ax)
                obs[b, i, beams + 4] = math.sin(th - psi)
                obs[b, i, beams + 5] = math.cos(th - psi)
            a_i = math.cos(err)
            m_i = math.sqrt(action[b, i, 0] ** 2 + action[b, i, 1] ** 2)
            s_i = min(max(v[b, i] * a_i / v_max, -1.0), 1.0)
            align_sum += a_i
            act_sum += m_i
            speed_sum += s_i
            if per_agent:
                capped = min(cap, r0 + alpha / (1.0 - a_i + eps) + beta * m_i)
                reward[b, i] = capped + speed_weight * s_i
            hx += math.cos(th)
            hy += math.sin(th)
            spread += math.sqrt((pos[b, i, 0] - cx) ** 2 + (pos[b, i, 1] - cy) ** 2)
            robots_hit += robot_contact[b, i]
            walls_hit += wall_contact[b, i]
            dx = pos[b, i, 0] - prev_pos[b, i, 0]
            dy = pos[b, i, 1] - prev_pos[b, i, 1]
            travelled[b, i] += math.sqrt(dx * dx + dy * dy)
            moved += travelled[b, i]
        alignment = align_sum / n
        if not per_agent:
            team = min(cap, r0 + alpha / (1.0 - alignment + eps) + beta * act_sum / n)
            team += speed_weight * speed_sum / n
            for i in range(n):
                reward[b, i] = team
        if progress_weight != 0.0:
            bonus = progress_weight * (arc[n] - centroid_arc[b]) / (v_max * dt)
            for i in range(n):
                reward[b, i] += bonus
        if contact_weight != 0.0:
            if per_agent:
                for i in range(n):
                    if robot_contact[b, i] or wall_contact[b, i]:
                        reward[b, i] -= contact_weight
            else:
                touching = 0
                for i in range(n):
                    if robot_contact[b, i] or wall_contact[b, i]:
                        touching += 1
                penalty = contact_weight * touching / n
                for i in range(n):
                    reward[b, i] -= penalty
        centroid_arc[b] = arc[n]
        at_goal = math.sqrt((cx - goal_x) ** 2 + (cy - goal_y) ** 2) <= goal_radius
        goal_reached[b] = goal_reached[b] or at_goal
        if at_goal and goal_weight != 0.0:
            bonus = goal_weight * r_max * max(max_cycles - steps[b], 0)
            for i in range(n):
                reward[b, i] += bonus
        terminated[b] = at_goal
        truncated[b] = steps[b] >= max_cycles and not at_goal
        info[b, ALIGNMENT] = alignment
        info[b, POLARIZATION] = math.sqrt(hx * hx + hy * hy) / n
        info[b, COHESION] = spread / n
        info[b, ROBOT_COLLISIONS] = robots_hit
        info[b, WALL_COLLISIONS] = walls_hit
        info[b, PROGRESS] = arc[n] / path_length
        info[b, TRAVELLED] = moved / n
        info[b, GOAL_REACHED] = 1.0 if goal_reached[b] else 0.0
        info[b, TIME] = steps[b] * dt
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
    centroid_arc,
    path_seg,
    path_tangent,
    path_seg_len,
    path_start_len,
    prm_values,
    obs,
    reward,
    info,
    terminated,
    truncated,
    n_chunks,
):
    """Every world, in `n_chunks` contiguous chunks of worlds (`_task_worlds` each); compiled
    twice below, as a serial loop and as a parallel (prange) one. Worlds are independent, so
    the results do not depend on the chunks."""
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
            centroid_arc,
            path_seg,
            path_tangent,
            path_seg_len,
            path_start_len,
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

PARALLEL_MIN_ROBOTS = 2048
"""`task_step` spreads the worlds over numba's threads when the batch holds at least this many
robots (B * n) in more than one world: below, starting the threads costs more than the step
(tens of microseconds)."""


def task_step(*arrays: object) -> None:
    """The task step of every world (arguments as `_task_worlds` takes them after its world
    range), on numba's threads when the batch is large enough (`PARALLEL_MIN_ROBOTS`) and
    threads are allowed (`flockzoo.sim._parallel.parallel_threads`)."""
    theta = arrays[2]
    assert isinstance(theta, np.ndarray)
    n_worlds, n = theta.shape
    if n_worlds > 1 and n_worlds * n >= PARALLEL_MIN_ROBOTS:
        threads = parallel_threads()
        if threads > 1:
            task_step_parallel(*arrays, threads)
            return
    task_step_serial(*arrays, 1)
