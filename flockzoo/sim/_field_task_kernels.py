"""Compiled CPU version of flock_v1's task step: observation, reward, metrics, episode flags.

The torch code (`BatchedFlock._finish_torch_v1`,
[`flockzoo.task.reward_v1`][flockzoo.task.reward_v1], [`flockzoo.metrics`][flockzoo.metrics],
`flockzoo.sim.field.sample_torch`) is the definition
and the CUDA path; this kernel does the same arithmetic in one compiled loop (see
`flockzoo.sim._task_kernels` for why) and the tests check that both give the same numbers.
The field is read with `flockzoo.sim.field.sample_point`, the path only for the optional
lookahead values. Output `info` columns follow
[`flockzoo.batched.INFO_KEYS_V1`][flockzoo.batched.INFO_KEYS_V1]. What it computes as flock_v0's
kernel does (parameters, observation, Eq. 3, flock metrics, episode flags) is written once in
`flockzoo.sim._task_shared`; this file keeps flock_v1's own: the field's direction as the
reference, its progress term, the contact events, the time-penalty reward and the goal region.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockzoo.sim._task_shared import (
    N_INFO,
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
from flockzoo.sim.field import sample_point

# the columns flock_v1 adds after flock_v0's (flockzoo.batched.INFO_KEYS_V1)
ARRIVED_FRACTION, CONTACT_EVENTS, DISTANCE_TO_GOAL, TIME_BOUND = (
    N_INFO,
    N_INFO + 1,
    N_INFO + 2,
    N_INFO + 3,
)
N_INFO_V1 = N_INFO + 4

_TINY = 1e-9  # flockzoo.batched._FIELD_TINY


@nb.njit(cache=True, nogil=True, inline="always")
def _reward(eq3_value: float, events: int, count: int, prm: TaskParams) -> float:
    """flock_v1's reward of `count` robots (`task.reward_v1`): a time penalty of dt per step,
    up to twice that as their Eq. 3 value falls from r_max to r0, and the contact penalty per
    robot for the `events` contacts they started this step."""
    span = prm.r_max - prm.r0
    return -prm.dt * (1.0 + (prm.r_max - eq3_value) / span) - prm.contact_weight * events / count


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
    obs,
    reward,
    info,
    terminated,
    truncated,
):
    """One flock_v1 task step for worlds first..last-1, every output written in place (the
    serial build: `task_worlds(0, B, ...)` steps every world).

    Inputs as `flockzoo.sim._task_kernels.task_worlds` takes them, with flock_v1's persistent
    state instead of the centroid arc: field_distance (B, n) D after the previous step,
    in_contact (B, n) bool, start_distance (B,) mean D at reset, time_bound (B,) [s]
    (field_distance and in_contact are updated); the field's grids (H, W) and params (4,);
    prm_values `tuple(TaskParams)`. info is (B, N_INFO_V1).
    """
    prm = TaskParams(*prm_values)
    path_arrays = (path_seg, path_tangent, path_seg_len, path_start_len)
    step_length = prm.v_max * prm.dt
    n = theta.shape[1]
    beams = ranges.shape[2]
    angle = np.empty(n, dtype=pos.dtype)
    arc = np.empty(n, dtype=pos.dtype)
    points = np.empty((n, 2), dtype=pos.dtype)
    for b in range(first, last):
        cx, cy = centroid(pos, b)
        if prm.lookahead > 0.0:
            project_robots(pos, b, points, path_arrays, angle, arc)

        align_sum = 0.0
        act_sum = 0.0
        progress_sum = 0.0
        events = 0
        inside = 0
        distance_sum = 0.0
        hx = 0.0
        hy = 0.0
        for i in range(n):
            th = theta[b, i]
            px = pos[b, i, 0]
            py = pos[b, i, 1]
            d_i, ux, uy = sample_point(grid_distance, grid_dir_x, grid_dir_y, grid_params, px, py)
            # theta - phi from phi's unit vector (ux, uy): no atan2, one sin/cos pair of theta
            cos_th = math.cos(th)
            sin_th = math.sin(th)
            cos_err = cos_th * ux + sin_th * uy
            sin_err = sin_th * ux - cos_th * uy
            observe_robot(obs, b, i, ranges, v, omega, sin_err, cos_err, prm)
            if prm.lookahead > 0.0:
                psi = lookahead_heading(arc[i], angle[i], prm, path_arrays)
                if arc[i] + prm.lookahead >= prm.path_length:  # the point ahead is the goal: phi
                    psi = math.atan2(uy, ux)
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
            if prm.per_agent:
                reward[b, i] = _reward(eq3(a_i, m_i, p_i, 1, prm), e_i, 1, prm)
            if math.sqrt((px - prm.goal_x) ** 2 + (py - prm.goal_y) ** 2) <= prm.goal_radius:
                inside += 1
            hx += cos_th
            hy += sin_th
        alignment = align_sum / n
        if not prm.per_agent:
            team = _reward(eq3(alignment, act_sum, progress_sum, n, prm), events, n, prm)
            for i in range(n):
                reward[b, i] = team
        end_episode(b, inside >= prm.needed, steps, goal_reached, terminated, truncated, prm)
        flock_info(
            info, b, pos, prev_pos, robot_contact, wall_contact, travelled, (cx, cy), alignment,
            (hx, hy), goal_reached, steps, prm,
        )  # fmt: skip
        mean_distance = distance_sum / n
        info[b, PROGRESS] = 1.0 - mean_distance / max(start_distance[b], _TINY)
        info[b, ARRIVED_FRACTION] = inside / n
        info[b, CONTACT_EVENTS] = events
        info[b, DISTANCE_TO_GOAL] = mean_distance
        info[b, TIME_BOUND] = time_bound[b]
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
    """flock_v1's task step of every world (arguments as `task_worlds` takes them after its
    world range), threaded as `flockzoo.sim._task_shared.step_on_threads` decides."""
    step_on_threads(task_worlds, task_step_parallel, PARALLEL_MIN_ROBOTS, arrays)
