"""Compiled CPU version of the task step: observation, reward, metrics, episode flags.

Why: after the physics, a step of the task is some forty small tensor operations (path
projection, observation assembly, reward, metrics). On the CPU each torch operation costs
microseconds of overhead, which for one world of nine robots is most of the step. This kernel
does the same arithmetic in one compiled loop. The torch code in [`flockzoo.task`][flockzoo.task],
[`flockzoo.metrics`][flockzoo.metrics] and `flockzoo.sim.path` stays the definition (and the CUDA
path); the tests check that both give the same numbers.

Output `info` columns follow [`flockzoo.batched.INFO_KEYS`][flockzoo.batched.INFO_KEYS]; the hull
area and the minimum distance columns are left to [`flockzoo.metrics`][flockzoo.metrics]' own
kernels. What flock_v1's kernel computes alike (parameters, observation, Eq. 3, flock metrics,
episode flags) is written once in `flockzoo.sim._task_shared`; this file keeps what is flock_v0's
own: the path's tangent as the reference direction, the along-path speed term, the progress and
arrival bonuses, and the centroid's goal test.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockzoo.sim._task_shared import (
    PARALLEL_MIN_ROBOTS,
    PROGRESS,
    TaskParams,
    centroid,
    chunk,
    end_episode,
    eq3,
    flock_info,
    hull_info,
    lookahead_heading,
    observe_robot,
    project_robots,
    step_on_threads,
)


@nb.njit(cache=True, nogil=True)
def task_worlds(
    first,
    last,
    prm_values,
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
    obs,
    reward,
    info,
    terminated,
    truncated,
):
    """One task step for worlds first..last-1; every output array is written in place (the
    serial build: `task_worlds(0, B, ...)` steps every world).

    pos, prev_pos (B, n, 2); theta, v, omega (B, n); ranges (B, n, beams) [m]; action
    (B, n, 2) clipped; contacts (B, n) bool; steps (B,) int64 after this step; travelled
    (B, n), goal_reached (B,) and centroid_arc (B,) updated in place. prm_values (first after
    the world range): `tuple(params)` of the core's `TaskParams`, rebuilt here from its own
    field order, so fields are read by name (numba unboxes a plain tuple on every call at a
    fraction of a named tuple's cost; docs/performance.md). Outputs: obs (B, n, beams + 4, or
    + 6 with the lookahead) float32, reward (B, n), info (B, 11) including the group-area and
    minimum-distance columns (the float64 kernels of `flockzoo.metrics`), terminated /
    truncated (B,) bool.
    """
    prm = TaskParams(*prm_values)
    path_arrays = (path_seg, path_tangent, path_seg_len, path_start_len)
    n = theta.shape[1]
    beams = ranges.shape[2]
    angle = np.empty(n + 1, dtype=pos.dtype)
    arc = np.empty(n + 1, dtype=pos.dtype)
    points = np.empty((n + 1, 2), dtype=pos.dtype)
    for b in range(first, last):
        cx, cy = centroid(pos, b)
        points[n, 0] = cx
        points[n, 1] = cy
        project_robots(pos, b, points, path_arrays, angle, arc)

        align_sum = 0.0
        act_sum = 0.0
        speed_sum = 0.0
        hx = 0.0
        hy = 0.0
        for i in range(n):
            th = theta[b, i]
            err = th - angle[i]
            cos_err = math.cos(err)
            observe_robot(obs, b, i, ranges, v, omega, math.sin(err), cos_err, prm)
            if prm.lookahead > 0.0:
                psi = lookahead_heading(arc[i], angle[i], prm, path_arrays)
                obs[b, i, beams + 4] = math.sin(th - psi)
                obs[b, i, beams + 5] = math.cos(th - psi)
            a_i = cos_err
            m_i = math.sqrt(action[b, i, 0] ** 2 + action[b, i, 1] ** 2)
            s_i = min(max(v[b, i] * a_i / prm.v_max, -1.0), 1.0)
            align_sum += a_i
            act_sum += m_i
            speed_sum += s_i
            if prm.per_agent:
                reward[b, i] = eq3(a_i, m_i, s_i, 1, prm)
            hx += math.cos(th)
            hy += math.sin(th)
        alignment = align_sum / n
        if not prm.per_agent:
            team = eq3(alignment, act_sum, speed_sum, n, prm)
            for i in range(n):
                reward[b, i] = team
        if prm.progress_weight != 0.0:
            bonus = prm.progress_weight * (arc[n] - centroid_arc[b]) / (prm.v_max * prm.dt)
            for i in range(n):
                reward[b, i] += bonus
        if prm.contact_weight != 0.0:
            if prm.per_agent:
                for i in range(n):
                    if robot_contact[b, i] or wall_contact[b, i]:
                        reward[b, i] -= prm.contact_weight
            else:
                touching = 0
                for i in range(n):
                    if robot_contact[b, i] or wall_contact[b, i]:
                        touching += 1
                penalty = prm.contact_weight * touching / n
                for i in range(n):
                    reward[b, i] -= penalty
        centroid_arc[b] = arc[n]
        at_goal = math.sqrt((cx - prm.goal_x) ** 2 + (cy - prm.goal_y) ** 2) <= prm.goal_radius
        if at_goal and prm.goal_weight != 0.0:
            bonus = prm.goal_weight * prm.r_max * max(prm.max_cycles - steps[b], 0)
            for i in range(n):
                reward[b, i] += bonus
        end_episode(b, at_goal, steps, goal_reached, terminated, truncated, prm)
        flock_info(
            info, b, pos, prev_pos, robot_contact, wall_contact, travelled, (cx, cy), alignment,
            (hx, hy), goal_reached, steps, prm,
        )  # fmt: skip
        info[b, PROGRESS] = arc[n] / prm.path_length
    hull_info(info, pos, first, last)


def _task_chunks(n_chunks, prm_values, *arrays):
    """Every world in `n_chunks` contiguous chunks of worlds, a `task_worlds` call each (the
    parameters apart from the arrays: numba's parallel loop takes a tuple of arrays, not one
    that also holds the parameters' tuple)."""
    n_worlds = arrays[2].shape[0]
    for c in nb.prange(n_chunks):
        first, last = chunk(c, n_chunks, n_worlds)
        task_worlds(first, last, prm_values, *arrays)


task_step_parallel = nb.njit(cache=True, nogil=True, parallel=True)(_task_chunks)


def task_step(*arrays: object) -> None:
    """The task step of every world (arguments as `task_worlds` takes them after its world
    range), on numba's threads when the batch is large enough (`PARALLEL_MIN_ROBOTS`) and
    threads are allowed (`flockzoo.sim._task_shared.step_on_threads`)."""
    step_on_threads(task_worlds, task_step_parallel, PARALLEL_MIN_ROBOTS, arrays)
