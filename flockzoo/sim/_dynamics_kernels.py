"""Compiled (numba) CPU kernel of the control step described in `flockzoo.sim.dynamics`.

Why a kernel: the step is dominated by the n^2 robot-pair tests of the neighbour law and the
contact loop. Vectorized torch allocates (B, n, n, 2) temporaries for each of them and pays
per-op overhead that dominates small populations; a loop per world touches each pair once and
allocates nothing but per-world scratch. The oracle in `tests/sim/dynamics_oracle.py` stays the
judge of correctness.

Large worlds (`GRID_MIN_ROBOTS` robots and more) find each robot's neighbours through a grid of
cells instead of testing all n - 1 others: only robots within the neighbour range or the
contact reach matter, and in a flock of 1,000 that is about 2 % of them (range 1.2 m, a flock
15 m across). The grid pass lists those robots, puts them in index order and adds their pulls
in that order, which is the dense pass's sum without its zeros, so both give the same numbers
bit for bit (`tests/sim/test_dynamics.py` compares them).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockzoo.sim._parallel import named_copy, parallel_threads
from flockzoo.sim._simd import simd_padded
from flockzoo.sim.dynamics import DynamicsParams, StepArrays

_TWO_PI = 2.0 * math.pi
CONTACT_CANDIDATES = 32
"""Contact candidates listed per robot (non-overlapping discs allow at most about 20 within
the candidate distance); beyond, that robot's contact test goes over every robot."""
GRID_MIN_ROBOTS = 256
"""Worlds of at least this many robots search neighbours through a grid of cells
(`_grid_sums`); smaller ones test every pair (`_dense_sums`), whose SIMD pass costs less than
binning below a few hundred robots."""
_CELL_SLACK = 1e-5
"""Relative slack of a cell's side over the search reach, so that float rounding of the cell
index never puts a robot within reach two cells away."""
_SORT_MAX = 64
"""Listed neighbours up to which `_grid_sums` insertion-sorts them (a flock at its spacing has
about 20 within range); more (a crowd packed closer) are ordered by one sweep over n."""


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _dense_sums(i, xs, ys, nb_range, nb_spacing, cand2, cand, pull_x, pull_y, pulled, near):
    """Robot i's neighbour pull (gx, gy) summed in index order, the number of robots pulling
    and of contact candidates, testing every robot; the candidates go into row i of `cand`."""
    n = xs.shape[0]
    xi = xs[i]
    yi = ys[i]
    # Pass 1 (SIMD, no data-dependent branch): every pair's pull toward robot j, zero out
    # of range, and whether j is a contact candidate.
    for j in range(n):
        dx = xs[j] - xi
        dy = ys[j] - yi
        d2 = dx * dx + dy * dy
        d = math.sqrt(d2)
        pull = (j != i) & (d > 0.0) & (d < nb_range)
        k = (d - nb_spacing) / (d if pull else 1.0)
        pull_x[j] = k * dx if pull else 0.0
        pull_y[j] = k * dy if pull else 0.0
        pulled[j] = pull
        near[j] = (j != i) & (d2 < cand2)
    # Pass 2: the sums in index order, as the one-loop kernel added them (adding the zero
    # of a pair out of range leaves a sum as it was: bit-identical results), and the
    # candidates listed in index order, branch-free (column CONTACT_CANDIDATES of `cand`
    # takes the overflow).
    gx = 0.0
    gy = 0.0
    count = 0
    n_cand = 0
    for j in range(n):
        gx += pull_x[j]
        gy += pull_y[j]
        count += pulled[j]
        cand[i, min(n_cand, CONTACT_CANDIDATES)] = j
        n_cand += near[j]
    return gx, gy, count, n_cand


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _bin_robots(xs, ys, reach):
    """Counting sort of the robots into square cells of side at least `reach`.

    Returns (x0, y0, inverse side, cells per row, rows, start, members): the robots of cell c
    are `members[start[c]:start[c + 1]]`, in index order. At most about 2 sqrt(n) cells per
    axis, so a flock spread far apart costs O(n) cells, not its area. Rows = 0 when a
    position is not finite (the caller then tests every pair)."""
    n = xs.shape[0]
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    for j in range(n):
        x = np.float64(xs[j])
        y = np.float64(ys[j])
        if not (math.isfinite(x) and math.isfinite(y)):
            return 0.0, 0.0, 0.0, 0, 0, np.empty(1, np.int64), np.empty(0, np.int64)
        x0 = min(x0, x)
        y0 = min(y0, y)
        x1 = max(x1, x)
        y1 = max(y1, y)
    per_axis = 2 * int(math.sqrt(n)) + 2
    side = max(reach * (1.0 + _CELL_SLACK), (x1 - x0) / per_axis, (y1 - y0) / per_axis)
    inv = 1.0 / side
    nx = int((x1 - x0) * inv) + 1
    ny = int((y1 - y0) * inv) + 1
    cell = np.empty(n, np.int64)
    start = np.zeros(nx * ny + 1, np.int64)
    for j in range(n):
        cx = min(nx - 1, int((np.float64(xs[j]) - x0) * inv))
        cy = min(ny - 1, int((np.float64(ys[j]) - y0) * inv))
        cell[j] = cy * nx + cx
        start[cell[j] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    members = np.empty(n, np.int64)
    for j in range(n):  # in index order, so every cell lists its robots in index order
        members[fill[cell[j]]] = j
        fill[cell[j]] += 1
    return x0, y0, inv, nx, ny, start, members


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _grid_sums(i, xs, ys, nb_range, nb_spacing, cand2, cand, grid, listed, flags):
    """`_dense_sums` for robot i through the cells of `grid` (`_bin_robots`): the robots of
    the 3 x 3 cells around it that pull it or are contact candidates, sorted into index order
    in `listed` (scratch of n), then the same sums over them in that order. The terms left
    out are the dense sum's zeros, so the results are the same bit for bit. `flags` (n,) is
    zero scratch, left zero."""
    x0, y0, inv, nx, ny, start, members = grid
    xi = xs[i]
    yi = ys[i]
    cx = min(nx - 1, int((np.float64(xi) - x0) * inv))
    cy = min(ny - 1, int((np.float64(yi) - y0) * inv))
    m = 0
    for row in range(max(0, cy - 1), min(ny, cy + 2)):
        for col in range(max(0, cx - 1), min(nx, cx + 2)):
            c = row * nx + col
            for t in range(start[c], start[c + 1]):
                j = members[t]
                dx = xs[j] - xi
                dy = ys[j] - yi
                d2 = dx * dx + dy * dy
                if j != i and (d2 < cand2 or math.sqrt(d2) < nb_range):
                    listed[m] = j
                    m += 1
    if m <= _SORT_MAX:
        for a in range(1, m):  # insertion sort: a few dozen robots in a flock
            j = listed[a]
            b = a - 1
            while b >= 0 and listed[b] > j:
                listed[b + 1] = listed[b]
                b -= 1
            listed[b + 1] = j
    else:  # a crowd: mark and sweep, O(n) like the dense pass rather than O(m^2)
        for a in range(m):
            flags[listed[a]] = 1
        m = 0
        for j in range(xs.shape[0]):
            if flags[j]:
                listed[m] = j
                m += 1
                flags[j] = 0
    gx = 0.0
    gy = 0.0
    count = 0
    n_cand = 0
    for a in range(m):
        j = listed[a]
        dx = xs[j] - xi
        dy = ys[j] - yi
        d2 = dx * dx + dy * dy
        d = math.sqrt(d2)
        if (d > 0.0) & (d < nb_range):
            k = (d - nb_spacing) / d
            gx += k * dx
            gy += k * dy
            count += 1
        if d2 < cand2:
            cand[i, min(n_cand, CONTACT_CANDIDATES)] = j
            n_cand += 1
    return gx, gy, count, n_cand


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _step_world(
    pos,
    theta,
    action,
    u,
    segments,
    prm,
    out_pos,
    out_theta,
    out_v,
    out_w,
    robot_contact,
    wall_contact,
    proposed,
    normal,
    stopped,
    tested_once,
    cand,
    cand_count,
    xs,
    ys,
    pull_x,
    pull_y,
    pulled,
    near,
    grid_min,
):
    """One world: pos (n, 2), theta (n,), action (n, 2), u (n,), outputs written in place;
    scratch: proposed, normal (n, 2), stopped, tested_once (n,) bool, cand
    (n, CONTACT_CANDIDATES + 1) and cand_count (n,) int64, xs, ys (n,) of pos's dtype,
    pull_x, pull_y (n,) float64, pulled, near (n,) int64; `grid_min` the robots from which
    neighbours are found through the grid (`GRID_MIN_ROBOTS`)."""
    (radius, max_speed, max_turn, dt, cruise, gain, nb_range, nb_spacing, nb_gain, spread) = prm
    n = theta.shape[0]
    n_seg = segments.shape[0]
    # Contact candidates: a robot moves at most max_speed * dt per step, so two robots can
    # touch after it (proposed pose against the other's new or old pose, < 2r) only if their
    # centres are now nearer than 2r + 2 max_speed dt (with slack for rounding, float32
    # included). Listed in index order during the neighbour loop, they spare the contact loop
    # its n^2 pairs; a robot with more than CONTACT_CANDIDATES of them (overlapping robots)
    # is tested against every robot, as before.
    cand_r = (2.0 * radius + 2.0 * max_speed * dt) * (1.0 + 1e-5) + 1e-6
    cand2 = cand_r * cand_r
    for j in range(n):  # contiguous coordinates: the pair loop vectorizes on them
        xs[j] = pos[j, 0]
        ys[j] = pos[j, 1]
    rows = 0
    if n >= grid_min:
        grid = _bin_robots(xs, ys, max(nb_range, cand_r))
        rows = grid[4]
        pulled[:] = 0  # the grid pass's flags
    else:  # unused: typed like the grid for the compiler
        grid = (0.0, 0.0, 0.0, 0, 0, np.empty(1, np.int64), np.empty(0, np.int64))
    for i in range(n):
        xi = xs[i]
        yi = ys[i]
        if rows > 0:
            gx, gy, count, n_cand = _grid_sums(
                i, xs, ys, nb_range, nb_spacing, cand2, cand, grid, near, pulled
            )
        else:
            gx, gy, count, n_cand = _dense_sums(
                i, xs, ys, nb_range, nb_spacing, cand2, cand, pull_x, pull_y, pulled, near
            )
        if count > 0:
            gx = nb_gain * gx / count
            gy = nb_gain * gy / count
        cand_count[i] = n_cand
        th = theta[i]
        c = math.cos(th)
        s = math.sin(th)
        dbx = cruise + max_speed * action[i, 0] + c * gx + s * gy
        dby = max_speed * action[i, 1] - s * gx + c * gy
        err = math.atan2(dby, dbx)
        w = min(max_turn, max(-max_turn, gain * err))
        v = min(max_speed, max(0.0, math.sqrt(dbx * dbx + dby * dby) * max(math.cos(err), 0.0)))
        mid = th + 0.5 * w * dt
        proposed[i, 0] = xi + v * dt * math.cos(mid)
        proposed[i, 1] = yi + v * dt * math.sin(mid)
        out_theta[i] = th + w * dt
        out_v[i] = v
        out_w[i] = w
        normal[i, 0] = 0.0
        normal[i, 1] = 0.0
        robot_contact[i] = False
        wall_contact[i] = False
        tested_once[i] = False

    # walls: depend on the proposed pose only
    for i in range(n):
        px = proposed[i, 0]
        py = proposed[i, 1]
        for q in range(n_seg):
            x0 = segments[q, 0]
            y0 = segments[q, 1]
            ex = segments[q, 2] - x0
            ey = segments[q, 3] - y0
            length2 = ex * ex + ey * ey
            t = 0.0
            if length2 > 0.0:
                t = min(1.0, max(0.0, ((px - x0) * ex + (py - y0) * ey) / length2))
            dx = px - (x0 + t * ex)
            dy = py - (y0 + t * ey)
            d = math.sqrt(dx * dx + dy * dy)
            if d < radius:
                wall_contact[i] = True
                if d > 0.0:
                    normal[i, 0] += dx / d
                    normal[i, 1] += dy / d
        stopped[i] = wall_contact[i]
    for i in range(n):
        if stopped[i]:
            out_pos[i, 0] = pos[i, 0]
            out_pos[i, 1] = pos[i, 1]
        else:
            out_pos[i, 0] = proposed[i, 0]
            out_pos[i, 1] = proposed[i, 1]

    # robots: repeat against the updated positions until nobody else has to stop
    two_r = 2.0 * radius
    for _ in range(n + 1):
        added = 0
        for i in range(n):
            if stopped[i] and tested_once[i]:
                continue
            tested_once[i] = True
            px = proposed[i, 0]
            py = proposed[i, 1]
            hit = False
            n_cand = cand_count[i]
            listed = n_cand <= CONTACT_CANDIDATES
            for q in range(n_cand if listed else n):
                j = cand[i, q] if listed else q
                if j == i:
                    continue
                dx = px - out_pos[j, 0]
                dy = py - out_pos[j, 1]
                d2 = dx * dx + dy * dy
                if d2 < two_r * two_r:
                    d = math.sqrt(d2)
                    hit = True
                    if d > 0.0:
                        normal[i, 0] += dx / d
                        normal[i, 1] += dy / d
            if hit:
                robot_contact[i] = True
                if not stopped[i]:
                    stopped[i] = True
                    added += 1
        if added == 0:
            break
        for i in range(n):
            if stopped[i]:
                out_pos[i, 0] = pos[i, 0]
                out_pos[i, 1] = pos[i, 1]

    for i in range(n):
        if stopped[i]:
            nx = normal[i, 0]
            ny = normal[i, 1]
            if nx == 0.0 and ny == 0.0:
                away = theta[i] + math.pi
            else:
                away = math.atan2(ny, nx)
            out_theta[i] = away + (u[i] - 0.5) * spread
            out_v[i] = 0.0
            out_w[i] = 0.0
        a = out_theta[i] + math.pi
        out_theta[i] = a - _TWO_PI * math.floor(a / _TWO_PI) - math.pi


def _step_batch(
    pos,
    theta,
    action,
    u,
    segments,
    prm,
    out_pos,
    out_theta,
    out_v,
    out_w,
    robot_contact,
    wall_contact,
    grid_min=GRID_MIN_ROBOTS,
):
    """All worlds; compiled twice below, as a serial loop and as a parallel (prange) one.
    `grid_min` is `GRID_MIN_ROBOTS` unless a test compares the two neighbour searches."""
    n_worlds, n = theta.shape
    for b in nb.prange(n_worlds):
        proposed = np.empty((n, 2), dtype=pos.dtype)
        normal = np.empty((n, 2), dtype=pos.dtype)
        stopped = np.empty(n, dtype=np.bool_)
        tested = np.empty(n, dtype=np.bool_)
        cand = np.empty((n, CONTACT_CANDIDATES + 1), dtype=np.int64)
        cand_count = np.empty(n, dtype=np.int64)
        # the dense pass's arrays padded (flockzoo.sim._simd) with NaN robots, which
        # pull nobody and touch nobody: its SIMD loop then has no scalar remainder
        m = n if n >= grid_min else simd_padded(n)
        xs = np.full(m, np.nan, dtype=pos.dtype)
        ys = np.full(m, np.nan, dtype=pos.dtype)
        pull_x = np.empty(m, dtype=np.float64)
        pull_y = np.empty(m, dtype=np.float64)
        pulled = np.empty(m, dtype=np.int64)
        near = np.empty(m, dtype=np.int64)
        _step_world(
            pos[b],
            theta[b],
            action[b],
            u[b],
            segments,
            prm,
            out_pos[b],
            out_theta[b],
            out_v[b],
            out_w[b],
            robot_contact[b],
            wall_contact[b],
            proposed,
            normal,
            stopped,
            tested,
            cand,
            cand_count,
            xs,
            ys,
            pull_x,
            pull_y,
            pulled,
            near,
            grid_min,
        )


step_serial = nb.njit(cache=True, nogil=True)(named_copy(_step_batch, "step_serial"))
step_parallel = nb.njit(cache=True, nogil=True, parallel=True)(
    named_copy(_step_batch, "step_parallel")
)

# Below this many robot pairs in the batch, thread start-up costs more than it saves.
_PARALLEL_MIN_PAIRS = 20_000


def step_numba(
    pos: np.ndarray,
    theta: np.ndarray,
    action: np.ndarray,
    u: np.ndarray,
    segments: np.ndarray,
    params: DynamicsParams,
) -> StepArrays:
    """Compiled step; numpy arrays in (one float dtype throughout), new numpy arrays out."""
    dtype = pos.dtype
    return step_numba_prepared(
        np.ascontiguousarray(pos),
        np.ascontiguousarray(theta),
        np.ascontiguousarray(action, dtype=dtype),
        np.ascontiguousarray(u, dtype=dtype),
        np.ascontiguousarray(segments, dtype=dtype),
        tuple(float(x) for x in params),
    )


def step_numba_prepared(
    pos: np.ndarray,
    theta: np.ndarray,
    action: np.ndarray,
    u: np.ndarray,
    segments: np.ndarray,
    prm: tuple[float, ...],
) -> StepArrays:
    """`step_numba` for callers whose arrays are
    C-contiguous and of pos's dtype already, with `prm` = `tuple(float(x) for x in params)`
    made once (the simulator's per-step path: no conversions, no tuple built per call)."""
    n_worlds, n = theta.shape
    out = new_state(pos, theta)
    parallel = n_worlds > 1 and n_worlds * n * n >= _PARALLEL_MIN_PAIRS and parallel_threads() > 1
    kernel = step_parallel if parallel else step_serial
    kernel(pos, theta, action, u, segments, prm, *out)
    return out


def new_state(pos: np.ndarray, theta: np.ndarray) -> StepArrays:
    """Uninitialized arrays for a step's new state, of pos's dtype: pos (B, n, 2), theta, v,
    omega (B, n) and the two contact flags (B, n) bool. New on every step: the caller keeps
    the previous state's arrays (the task step reads the positions before the step)."""
    shape = theta.shape
    return StepArrays(
        np.empty_like(pos),
        np.empty_like(theta),
        np.empty(shape, dtype=pos.dtype),
        np.empty(shape, dtype=pos.dtype),
        np.empty(shape, dtype=np.bool_),
        np.empty(shape, dtype=np.bool_),
    )
