"""What the compiled task steps of flock_v0 and flock_v1 share: their parameters, the `info`
columns they have in common, and the arithmetic both versions do alike.

Why one home: `flockzoo.sim._task_kernels` (flock_v0) and `flockzoo.sim._field_task_kernels`
(flock_v1) assemble the same observation from the LiDAR and the speeds, score alignment and
effort with the same capped Eq. 3, and report the same flock metrics and episode flags; only
the reference direction, the progress term and the goal test differ. Those shared pieces are
written here once, so a fix to one version cannot miss the other. Each helper is the kernels'
former code, expression for expression, so the numbers are those of the inlined loops bit for
bit (the rollout hashes of both versions were compared); the helpers are inlined into the
kernels (`inline="always"`), so the loops compile as they did when written out by hand.

numba's cache checks only the source file of the function it caches: a kernel cached before
this file changed keeps its old copy of these helpers until its own file changes or the cache
is cleared (`python -m flockzoo.coldstart` rebuilds it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numba as nb
import numpy as np

from flockzoo.metrics import hull_areas_and_min_distances
from flockzoo.sim._parallel import parallel_threads
from flockzoo.sim.path import point_at_arc, project_points
from flockzoo.task import LOOKAHEAD_MIN_DISTANCE

if TYPE_CHECKING:
    from flockzoo.config import FlockConfig

# columns of ``info`` (must match flockzoo.batched.INFO_KEYS; flock_v1 appends its own)
ALIGNMENT, POLARIZATION, COHESION, GROUP_AREA, MIN_DISTANCE = 0, 1, 2, 3, 4
ROBOT_COLLISIONS, WALL_COLLISIONS, PROGRESS, TRAVELLED, GOAL_REACHED, TIME = 5, 6, 7, 8, 9, 10
N_INFO = 11

PARALLEL_MIN_ROBOTS = 2048
"""A task step spreads the worlds over numba's threads when the batch holds at least this many
robots (B * n) in more than one world: below, starting the threads costs more than the step
(tens of microseconds)."""


class TaskParams(NamedTuple):
    """The scalars a task kernel reads, by name (a numba-typed named tuple: a field added
    or reordered here cannot shift the others). Built by `from_config` only. One type for
    both versions: flock_v0's kernel reads all but `needed`, flock_v1's all but
    `progress_weight` and `goal_weight`."""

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
        needed: int,
        path_length: float,
    ) -> TaskParams:
        """The parameters of a core with `config` on a map with this goal point and radius
        [m], `needed` robots in the goal region for flock_v1's success, and its reference
        path's length [m] (types fixed, so one compiled signature)."""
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
            progress_weight=float(c.reward_progress),
            contact_weight=float(c.reward_contact),
            speed_weight=float(c.reward_speed),
            goal_weight=float(c.reward_goal),
            lookahead=float(c.path_lookahead),
        )


@nb.njit(cache=True, nogil=True, inline="always")
def centroid(pos: np.ndarray, b: int) -> tuple[float, float]:
    """The mean position (x, y) of world `b`'s robots, pos (B, n, 2), summed in robot order in
    float64."""
    n = pos.shape[1]
    cx = 0.0
    cy = 0.0
    for i in range(n):
        cx += pos[b, i, 0]
        cy += pos[b, i, 1]
    cx /= n
    cy /= n
    return cx, cy


@nb.njit(cache=True, nogil=True, inline="always")
def project_robots(
    pos: np.ndarray,
    b: int,
    points: np.ndarray,
    path_arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    angle: np.ndarray,
    arc: np.ndarray,
) -> None:
    """The path tangent angle and arc length of world `b`'s robots into angle[:n], arc[:n]:
    their positions are copied into points[:n] (m, 2), m >= n, and every row of `points` is
    projected (rows past n are the caller's: flock_v0 adds the flock centroid). path_arrays:
    (segments, tangent, seg_length, start_length) as `project_points` takes them."""
    for i in range(pos.shape[1]):
        points[i, 0] = pos[b, i, 0]
        points[i, 1] = pos[b, i, 1]
    path_seg, path_tangent, path_seg_len, path_start_len = path_arrays
    project_points(points, path_seg, path_tangent, path_seg_len, path_start_len, angle, arc)


@nb.njit(cache=True, nogil=True, inline="always")
def observe_robot(
    obs: np.ndarray,
    b: int,
    i: int,
    ranges: np.ndarray,
    v: np.ndarray,
    omega: np.ndarray,
    sin_err: float,
    cos_err: float,
    prm: TaskParams,
) -> None:
    """Robot `i` of world `b`'s observation up to the lookahead values: its clipped LiDAR
    ranges over the maximum range, its speeds over their maxima, and the sine and cosine of
    its heading error against the task's reference direction (the version's own)."""
    beams = ranges.shape[2]
    for k in range(beams):
        r = min(max(ranges[b, i, k], prm.range_min), prm.range_max)
        obs[b, i, k] = r / prm.range_max
    obs[b, i, beams] = v[b, i] / prm.v_max
    obs[b, i, beams + 1] = omega[b, i] / prm.w_max
    obs[b, i, beams + 2] = sin_err
    obs[b, i, beams + 3] = cos_err


@nb.njit(cache=True, nogil=True, inline="always")
def lookahead_heading(
    arc: float,
    tangent: float,
    prm: TaskParams,
    path_arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> float:
    """psi of `task.lookahead_error` for a robot whose nearest path point is at `arc` [m],
    where the path's tangent angle is `tangent`: the direction from that point to the path
    point `prm.lookahead` further on, or the tangent where the two are closer than
    `LOOKAHEAD_MIN_DISTANCE` (at the goal). flock_v1 replaces it by the field's direction
    where the point ahead is the goal."""
    path_seg, _, path_seg_len, path_start_len = path_arrays
    ax, ay = point_at_arc(arc + prm.lookahead, path_seg, path_seg_len, path_start_len)
    px, py = point_at_arc(arc, path_seg, path_seg_len, path_start_len)
    ax -= px
    ay -= py
    if math.sqrt(ax * ax + ay * ay) >= LOOKAHEAD_MIN_DISTANCE:
        return math.atan2(ay, ax)
    return tangent


@nb.njit(cache=True, nogil=True, inline="always")
def eq3(alignment: float, effort: float, speed: float, count: int, prm: TaskParams) -> float:
    """The capped alignment and effort reward plus the speed term (the paper's Eq. 3 with
    flockzoo's speed term) of `count` robots: `alignment` their mean cos of heading error,
    `effort` and `speed` the sums of their action magnitudes and speed terms (flock_v0's
    along-path speed, flock_v1's field progress). One robot (count 1: the per-agent reward)
    or the flock (count n: the team reward); dividing a sum by 1 changes no bit."""
    cap = prm.r_max - prm.speed_weight
    capped = min(cap, prm.r0 + prm.alpha / (1.0 - alignment + prm.eps) + prm.beta * effort / count)
    return capped + prm.speed_weight * speed / count


@nb.njit(cache=True, nogil=True, inline="always")
def end_episode(
    b: int,
    done: bool,
    steps: np.ndarray,
    goal_reached: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    prm: TaskParams,
) -> None:
    """World `b`'s episode flags after a step: `done` (the version's goal test) terminates it
    and marks the goal reached for the episode; the time limit truncates it otherwise."""
    goal_reached[b] = goal_reached[b] or done
    terminated[b] = done
    truncated[b] = steps[b] >= prm.max_cycles and not done


@nb.njit(cache=True, nogil=True, inline="always")
def flock_info(
    info: np.ndarray,
    b: int,
    pos: np.ndarray,
    prev_pos: np.ndarray,
    robot_contact: np.ndarray,
    wall_contact: np.ndarray,
    travelled: np.ndarray,
    center: tuple[float, float],
    alignment: float,
    heading_sum: tuple[float, float],
    goal_reached: np.ndarray,
    steps: np.ndarray,
    prm: TaskParams,
) -> None:
    """World `b`'s info columns that both versions compute alike (all but `PROGRESS`, the
    hull area and the minimum distance, and flock_v1's own), and its robots' `travelled`
    advanced by this step: `center` the flock centroid, `alignment` the mean cos of heading
    error, `heading_sum` the sums of the robots' (cos, sin) of heading."""
    cx, cy = center
    hx, hy = heading_sum
    n = pos.shape[1]
    spread = 0.0
    robots_hit = 0
    walls_hit = 0
    moved = 0.0
    for i in range(n):
        spread += math.sqrt((pos[b, i, 0] - cx) ** 2 + (pos[b, i, 1] - cy) ** 2)
        robots_hit += robot_contact[b, i]
        walls_hit += wall_contact[b, i]
        dx = pos[b, i, 0] - prev_pos[b, i, 0]
        dy = pos[b, i, 1] - prev_pos[b, i, 1]
        travelled[b, i] += math.sqrt(dx * dx + dy * dy)
        moved += travelled[b, i]
    info[b, ALIGNMENT] = alignment
    info[b, POLARIZATION] = math.sqrt(hx * hx + hy * hy) / n
    info[b, COHESION] = spread / n
    info[b, ROBOT_COLLISIONS] = robots_hit
    info[b, WALL_COLLISIONS] = walls_hit
    info[b, TRAVELLED] = moved / n
    info[b, GOAL_REACHED] = 1.0 if goal_reached[b] else 0.0
    info[b, TIME] = steps[b] * prm.dt


@nb.njit(cache=True, nogil=True, inline="always")
def hull_info(info: np.ndarray, pos: np.ndarray, first: int, last: int) -> None:
    """The group-area and minimum-distance columns of worlds first..last-1, from
    `flockzoo.metrics`' float64 kernel."""
    points64 = pos[first:last].astype(np.float64)
    areas, closest = hull_areas_and_min_distances(points64)
    for b in range(first, last):
        info[b, GROUP_AREA] = areas[b - first]
        info[b, MIN_DISTANCE] = closest[b - first]


@nb.njit(cache=True, nogil=True, inline="always")
def chunk(c: int, n_chunks: int, n_worlds: int) -> tuple[int, int]:
    """The worlds (first, last) of chunk `c` of `n_chunks` contiguous chunks."""
    return c * n_worlds // n_chunks, (c + 1) * n_worlds // n_chunks


def step_on_threads(
    worlds: Callable[..., Any],
    chunks: Callable[..., Any],
    min_robots: int,
    arrays: tuple[Any, ...],
) -> None:
    """A version's task step of every world: `chunks(threads, *arrays)`, its parallel build,
    when the batch holds at least `min_robots` robots in more than one world and threads are
    allowed (`flockzoo.sim._parallel.parallel_threads`), else `worlds(0, B, *arrays)`, its
    serial kernel. `arrays` as the kernel takes them after its world range (the parameters'
    tuple, then the arrays, theta third). Worlds are independent, so the results do not
    depend on the chunks."""
    theta = arrays[3]
    assert isinstance(theta, np.ndarray)
    n_worlds, n = theta.shape
    if n_worlds > 1 and n_worlds * n >= min_robots:
        threads = parallel_threads()
        if threads > 1:
            chunks(min(threads, n_worlds), *arrays)
            return
    worlds(0, n_worlds, *arrays)
