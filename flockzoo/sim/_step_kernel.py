"""A whole step of one world in one compiled call: dynamics, LiDAR and task, serially.

Why: at B = 1 (the PettingZoo env's fast path, `BatchedFlock._step_arrays`) the three
kernels' own work is small, and calling them one by one from Python cost as much again: each
call unboxes 12 to 25 arrays and scalars, and each wrapper checks its inputs and picks its
serial or parallel build. One call pays that once (the times: docs/performance.md).

The results are those of the three calls bit for bit: the same compiled functions (the
serial builds `_dynamics_kernels.step_serial`, `lidar_serial`, `task_step_serial`) run in the
same order on the same arrays. `step_serial` runs flock_v0's task kernel and
`step_serial_v1` flock_v1's (`flockzoo.sim._field_task_kernels`), both after the same
`physics_serial`. It is used only where the three dispatchers would have chosen their serial
builds (one world, and a LiDAR below `flockzoo.sim.lidar.PARALLEL_MIN_WORK` or one thread).
"""

from __future__ import annotations

import numba as nb

from flockzoo.sim._dynamics_kernels import step_serial as dynamics_step_serial
from flockzoo.sim._field_task_kernels import task_step_serial as field_task_step_serial
from flockzoo.sim._lidar_kernels import lidar_serial
from flockzoo.sim._task_kernels import task_step_serial


@nb.njit(cache=True, nogil=True)
def physics_serial(
    pos,
    theta,
    action,
    u,
    segments,
    dynamics,
    new_state,
    radius,
    range_min,
    range_max,
    cos_tab,
    sin_tab,
    grid_min,
    occupancy,
    ranges,
    steps,
):
    """The world's part of a step: `pos`, `theta` (B, n) the state before it, `action`
    (B, n, 2) clipped, `u` (B, n) the wild-motion draws, `segments` (S, 4), `dynamics` the
    dynamics parameters (`World.kernel_inputs`); `new_state` the six arrays the dynamics write
    (`_dynamics_kernels.new_state`), then the LiDAR's spec and tables (`lidar_serial`'s
    arguments) and its output `ranges` (B, n, beams); `steps` is advanced by one."""
    new_pos, new_theta, new_v, new_omega, robot_contact, wall_contact = new_state
    dynamics_step_serial(
        pos,
        theta,
        action,
        u,
        segments,
        dynamics,
        new_pos,
        new_theta,
        new_v,
        new_omega,
        robot_contact,
        wall_contact,
    )
    for b in range(steps.shape[0]):
        steps[b] += 1
    lidar_serial(
        new_pos,
        new_theta,
        segments,
        radius,
        range_min,
        range_max,
        cos_tab,
        sin_tab,
        ranges,
        grid_min,
        occupancy,
    )


@nb.njit(cache=True, nogil=True)
def step_serial(
    pos,
    theta,
    action,
    u,
    segments,
    dynamics,
    new_state,
    radius,
    range_min,
    range_max,
    cos_tab,
    sin_tab,
    grid_min,
    occupancy,
    ranges,
    steps,
    travelled,
    goal_reached,
    centroid_arc,
    path_arrays,
    task_values,
    obs,
    reward,
    info,
    terminated,
    truncated,
):
    """One flock_v0 step of every world: `physics_serial`'s arguments, then the rest as
    `task_step_serial` takes them after the state and ranges."""
    physics_serial(
        pos, theta, action, u, segments, dynamics, new_state, radius, range_min, range_max,
        cos_tab, sin_tab, grid_min, occupancy, ranges, steps,
    )  # fmt: skip
    new_pos, new_theta, new_v, new_omega, robot_contact, wall_contact = new_state
    path_seg, path_tangent, path_seg_len, path_start_len = path_arrays
    task_step_serial(
        new_pos, pos, new_theta, new_v, new_omega, ranges, action, robot_contact, wall_contact,
        steps, travelled, goal_reached, centroid_arc, path_seg, path_tangent, path_seg_len,
        path_start_len, task_values, obs, reward, info, terminated, truncated, 1,
    )  # fmt: skip


@nb.njit(cache=True, nogil=True)
def step_serial_v1(
    pos,
    theta,
    action,
    u,
    segments,
    dynamics,
    new_state,
    radius,
    range_min,
    range_max,
    cos_tab,
    sin_tab,
    grid_min,
    occupancy,
    ranges,
    steps,
    travelled,
    goal_reached,
    field_state,
    path_arrays,
    field_arrays,
    task_values,
    obs,
    reward,
    info,
    terminated,
    truncated,
):
    """One flock_v1 step of every world: `physics_serial`'s arguments, then the rest as
    `_field_task_kernels.task_step_serial` takes them after the state and ranges
    (`field_state`: field_distance, in_contact, start_distance, time_bound; `field_arrays`:
    the field's grids and params)."""
    physics_serial(
        pos, theta, action, u, segments, dynamics, new_state, radius, range_min, range_max,
        cos_tab, sin_tab, grid_min, occupancy, ranges, steps,
    )  # fmt: skip
    new_pos, new_theta, new_v, new_omega, robot_contact, wall_contact = new_state
    field_distance, in_contact, start_distance, time_bound = field_state
    path_seg, path_tangent, path_seg_len, path_start_len = path_arrays
    grid_distance, grid_dir_x, grid_dir_y, grid_params = field_arrays
    field_task_step_serial(
        new_pos, pos, new_theta, new_v, new_omega, ranges, action, robot_contact, wall_contact,
        steps, travelled, goal_reached, field_distance, in_contact, start_distance, time_bound,
        path_seg, path_tangent, path_seg_len, path_start_len, grid_distance, grid_dir_x,
        grid_dir_y, grid_params, task_values, obs, reward, info, terminated, truncated, 1,
    )  # fmt: skip
