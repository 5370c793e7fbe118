"""Compiled (numba) CPU kernels of the LiDAR described in `flockzoo.sim.lidar`.

Why a kernel: testing every beam against every robot and every segment costs
B * n * n_beams * (n + S) ray tests, almost all of them misses. Per robot these kernels

1. drop every segment farther than `range_max` (point-segment distance, `segment_near`) and
   every robot whose disc starts beyond `range_max`;
2. test a surviving object only on the beams inside the angular interval it subtends (the
   arc between a segment's endpoints; phi +- asin(r/d) for a disc), wrapping around 2*pi;
   a segment on every beam where there are at most `SEGMENT_ALL_BEAMS`.

Every reading is then the minimum over the exact ray tests of the objects that can reach its
beam, whatever their order: the readings equal those of testing every beam against every
object in range, bit for bit (`tests/sim/lidar_exact.py` is that judge).

Worlds of fewer than `grid_min` robots (`flockzoo.sim.lidar.GRID_MIN_ROBOTS`, the common
case) go through `scan_dense`, which splits a robot's neighbours into passes without
data-dependent branches: one SIMD pass computes every neighbour's distance, angle and
nearest beam; a scalar pass tests each on that beam alone (all a disc narrower than half a
beam spacing can reach: most of a flock); the few wider discs, listed branch-free, are tested
on the three beams around their centre (all a disc narrower than 1.5 spacings can reach), the
nearer ones on the seven (up to 3.5 spacings), and only discs wider still beam by beam.
Mispredicted branches and loops of a count that varies per object, not arithmetic, were what
the one-loop kernel spent its time on, and the passes and fixed windows remove them (see
docs/performance.md). The walls come last there, each in range on every beam (a fixed count
again, in SIMD over beam arrays padded to whole registers; computing its interval cost more
than the tests it saved at 36 beams).

In larger worlds the robots are binned into a uniform grid (`build_grid`): each robot
(`scan_robot`) visits the cells in rings nearest first and skips, from the second ring on, a
cell that lies beyond range or whose every disc is hidden behind what the beams able to reach
it already read (`_cell_hidden`). Exact, and a large gain where the flock is wider than the
range.

Tried and measured slower (CPU time, n = 100, B = 64, 36 beams): visiting neighbours nearest
first (a counting sort into distance buckets: the saved ray tests cost less than the sort);
occlusion tests on the beams of a disc (they mispredict); the one-beam test in SIMD with the
beam direction from a polynomial sine/cosine instead of the table (LLVM does not vectorize the
table lookup, a gather; the vector square roots and polynomials cost more than the scalar
gathers); the three-beam test of every neighbour instead of the listed wide ones; a third
list (discs needing only one of the beams beside their nearest, the other culled): each list
costs a store and a count in the loop over every neighbour, more than the tests it saves;
the three-beam discs' side beams gathered and tested in SIMD like pass 2 (7 % slower: the
gathers' stores cost more than the scalar tests); the walls skipped where every reading is
nearer (almost every robot of a flock has a beam open to range_max). Array-taking helpers
as plain (not numba-inlined) calls, to let LLVM inline them and prune their reference
counts: 1-7 % slower (LLVM leaves the larger ones as calls).

Culling intervals are conservative (a slightly wider bound than asin, a polynomial atan2 with
its error added as margin): they may admit a beam that misses, which the exact ray test then
rejects, never the reverse. Numbers are computed in float64 whatever the input dtype (inputs
are read through `np.float64`: numba's `float()` keeps a float32 a float32) and written into
`out` (float32 or float64). Nothing is allocated per robot: scratch arrays are allocated once
per chunk of robots; a robot's readings are built in a float64 row and copied into `out` once.

The geometric tolerances (`PARALLEL_EPS`, `SEGMENT_EPS`) are shared with the torch and
reference implementations so that all three agree on degenerate rays.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockzoo.sim._simd import simd_padded

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
PARALLEL_EPS = 1e-12
"""|cross(beam, edge)| [m] at or below which a beam is treated as parallel to a segment."""
SEGMENT_EPS = 1e-9
"""Slack on the segment parameter s in [0, 1], so a ray through a shared corner never slips
between the two segments meeting there because of rounding."""
BEAM_EPS = 1e-6
"""Margin [beam spacings] added on both sides of every culling interval."""
ATAN_TOL = 1e-5
"""Margin [rad] covering the error of `fast_atan2` (max error 1.7e-6 rad, tested)."""
GRID_MAX_SIDE = 64
"""Most grid cells along either axis of `build_grid`."""
SQRT_HALF = math.sqrt(0.5)
SEGMENT_ALL_BEAMS = 64
"""Up to this many beams a segment in range is tested on every beam (5 SIMD steps at 36
beams), without the angular interval; beyond, on its interval's runs only."""
WINDOW_HALF = 3
"""The dense scan tests a disc narrower than WINDOW_HALF + 1/2 beam spacings (and wider than
1.5) on the 2 * WINDOW_HALF + 1 beams around its centre, all of them: a fixed count."""
ON_SEGMENT_EPS = 1e-12
"""Distance [m] from a ray origin to a segment below which every beam is tested against it
(the angular interval degenerates when the origin lies on the segment)."""


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def fast_atan2(y, x):
    """atan2(y, x) [rad] to within 1.7e-6 rad, several times cheaper than libm's.

    Octant reduction plus an odd degree-11 minimax polynomial of atan on [0, 1], written
    with selects only (no branch), so that a loop over neighbours vectorizes. Used only for
    culling intervals, which are widened by `ATAN_TOL`; returns 0 for (0, 0).
    """
    ax = abs(x)
    ay = abs(y)
    a = min(ax, ay) / max(ax, ay, 1e-300)  # 0 for (0, 0)
    s = a * a
    r = a * (
        0.99997726
        + s
        * (-0.33262347 + s * (0.19354346 + s * (-0.11643287 + s * (0.05265332 + s * -0.01172120))))
    )
    r = HALF_PI - r if ay > ax else r
    r = math.pi - r if x < 0.0 else r
    return -r if y < 0.0 else r


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _nearest_beam(u, nf, inv_n):
    """Index in [0, nf), as a float, of the beam nearest to the direction u [beam units from
    the heading, any real]; 0 for a non-finite u. Floating-point reduction, no integer
    division or int/float round trip (np.floor stays a float; numba's math.floor returns an
    int); select-only, so it vectorizes."""
    kc = np.floor(u + 0.5)
    kc -= nf * np.floor(kc * inv_n)
    kc = kc - nf if kc >= nf else kc
    return kc if (kc >= 0.0) & (kc < nf) else 0.0


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _disc_hit(qx, qy, dx, dy, cc):
    """Distance along the unit beam (dx, dy) from the origin to the disc of centre (qx, qy)
    and cc = |q|^2 - r^2 > 0, inf on a miss; branch-free. bb - sqrt(disc) without the
    division of the cancellation-free form: its absolute error is a few ulp of bb
    (<= range_max), far inside the tests' tolerance."""
    bb = qx * dx + qy * dy
    disc = bb * bb - cc
    t = bb - math.sqrt(max(disc, 0.0))
    return t if (bb > 0.0) & (disc >= 0.0) else math.inf


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _beam_range(u_lo, u_hi, n_beams, inv_n):
    """The beams whose angle, in beam units from the heading, lies in [u_lo, u_hi]: returns
    (first beam in [0, n_beams), count), to walk first, first + 1, ... modulo n_beams.

    Floating-point reduction instead of integer `%`: a 64-bit division per object costs
    more than everything else it does. inv_n = 1 / n_beams.
    """
    base = math.floor(u_lo * inv_n) * n_beams
    k0 = math.ceil(u_lo - base)
    count = math.floor(u_hi - base) - k0 + 1.0
    if count >= n_beams:
        return 0, n_beams
    if count <= 0.0:
        return 0, 0
    k = int(k0)
    if k >= n_beams:
        k -= n_beams
    return k, int(count)


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _cell_hidden(qx, qy, half_diag, row, n_beams, radius, range_max, th_red, scale, inv_n, margin):
    """True when no disc centred in the grid cell of centre (qx, qy) (relative to the ray
    origin) and half-diagonal `half_diag` can lower any of the n_beams readings of `row`:
    either the cell lies beyond range, or every beam that can reach it already reads no more
    than the nearest possible hit, (distance to the cell) - half_diag - radius."""
    dc2 = qx * qx + qy * qy
    dc = math.sqrt(dc2)
    lim = dc - half_diag - radius
    if lim >= range_max:
        return True
    rc = half_diag + radius  # every disc of the cell lies within rc of its centre
    if not (dc > rc):
        return False
    # Angular half-width of the disc of radius rc, widened as in _disc.
    w = rc / math.sqrt(max(dc2 - rc * rc, 1e-300)) * scale + margin
    u = (fast_atan2(qy, qx) - th_red) * scale
    k, count = _beam_range(u - w, u + w, n_beams, inv_n)
    for _ in range(count):
        if row[k] > lim:
            return False
        k = k + 1 if k + 1 < n_beams else 0
    return True


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def build_grid(pos, b, occupancy, cell_start, cursor, items, grid_f, grid_i):
    """Bin the finite robots of world b into a uniform grid (a counting sort).

    The grid spans the robots' bounding box with square cells of side h, sized for about
    `occupancy` robots per cell and at most `GRID_MAX_SIDE` cells a side. Writes
    cell_start (cells + 1,) offsets into items (n,) robot indices, cell by cell, row-major;
    grid_f = (x0, y0, h, slack) [m], grid_i = (nx, ny). `slack` bounds the rounding of the
    cell bounds. No finite robot: one empty cell. cursor (>= cells,) is scratch.
    """
    n = pos.shape[1]
    x_lo = math.inf
    y_lo = math.inf
    x_hi = -math.inf
    y_hi = -math.inf
    m = 0
    for j in range(n):
        x = float(pos[b, j, 0])
        y = float(pos[b, j, 1])
        if math.isfinite(x) and math.isfinite(y):
            x_lo = min(x_lo, x)
            x_hi = max(x_hi, x)
            y_lo = min(y_lo, y)
            y_hi = max(y_hi, y)
            m += 1
    if m == 0:  # one empty cell
        cell_start[0] = 0
        cell_start[1] = 0
        grid_f[2] = math.inf
        grid_i[0] = 1
        grid_i[1] = 1
        return
    sx = x_hi - x_lo
    sy = y_hi - y_lo
    area = sx * sy
    h = math.sqrt(area * occupancy / m) if area > 0.0 else max(sx, sy) * occupancy / m
    side = GRID_MAX_SIDE - 1.0
    h = max(h, sx / side, sy / side) * (1.0 + 1e-9)
    if not (h > 0.0):  # every robot at one point
        h = 1.0
    nx = int(sx / h) + 1
    ny = int(sy / h) + 1
    n_cells = nx * ny
    for c in range(n_cells + 1):
        cell_start[c] = 0
    for j in range(n):
        x = float(pos[b, j, 0])
        y = float(pos[b, j, 1])
        if math.isfinite(x) and math.isfinite(y):
            c = min(int((x - x_lo) / h), nx - 1) + nx * min(int((y - y_lo) / h), ny - 1)
            cell_start[c + 1] += 1
    for c in range(n_cells):
        cell_start[c + 1] += cell_start[c]
        cursor[c] = cell_start[c]
    for j in range(n):
        x = float(pos[b, j, 0])
        y = float(pos[b, j, 1])
        if math.isfinite(x) and math.isfinite(y):
            c = min(int((x - x_lo) / h), nx - 1) + nx * min(int((y - y_lo) / h), ny - 1)
            items[cursor[c]] = j
            cursor[c] += 1
    grid_f[0] = x_lo
    grid_f[1] = y_lo
    grid_f[2] = h
    grid_f[3] = 1e-9 * (h + abs(x_lo) + abs(y_lo) + sx + sy)
    grid_i[0] = nx
    grid_i[1] = ny


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _fill(row, value):
    """Every reading of `row` to `value` (NaN for a non-finite pose, range_min for a ray
    origin inside another robot's disc), its padding included."""
    for k in range(row.shape[0]):
        row[k] = value


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _floor_readings(row, range_min):
    """Readings nearer than range_min read range_min (the sensor's dead zone)."""
    for k in range(row.shape[0]):
        if row[k] < range_min:
            row[k] = range_min


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def start_scan(px, py, th, range_max, cos_tab, sin_tab, row, dir_x, dir_y):
    """Start the scan of a robot at (px, py) with heading th: the first n_beams =
    len(cos_tab) readings of `row` to range_max, (dir_x, dir_y) to those beams' unit vectors
    (the three arrays may be longer: `_scan_range` pads them). Returns (finite, th_red, scale,
    inv_n, margin): whether the pose is finite (if not, `row` reads NaN and the scan is over),
    the heading reduced to [0, 2*pi), radians -> beam units, 1 / n_beams and the culling
    margin [beam units]."""
    n_beams = cos_tab.shape[0]
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(th)):
        _fill(row, np.nan)
        return False, 0.0, 0.0, 0.0, 0.0
    ct = math.cos(th)
    st = math.sin(th)
    for k in range(n_beams):
        row[k] = range_max
        dir_x[k] = cos_tab[k] * ct - sin_tab[k] * st
        dir_y[k] = sin_tab[k] * ct + cos_tab[k] * st
    scale = n_beams / TWO_PI  # radians -> beam units
    inv_n = 1.0 / n_beams
    th_red = th - TWO_PI * math.floor(th / TWO_PI)  # keeps beam units bounded for any theta
    margin = ATAN_TOL * scale + BEAM_EPS  # [beam units]
    return True, th_red, scale, inv_n, margin


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _segment_hit(ax, ay, bx, by, ex, ey, dx, dy):
    """Distance along the unit beam (dx, dy) from the origin to the segment a-b (relative to
    the origin; e = b - a), inf on a miss. A segment on the beam's line is hit at its
    nearest point. Selects only, no branch, so that a loop over beams vectorizes: the
    branches of one test per beam mispredicted and cost more than the division of the
    parallel case's discarded lane. The one ray-segment test of every numba path."""
    denom = dx * ey - dy * ex
    cr_ad = ax * dy - ay * dx
    par = abs(denom) <= PARALLEL_EPS
    safe = 1.0 if par else denom
    t = (ax * ey - ay * ex) / safe
    sp = cr_ad / safe
    miss = (t < 0.0) | (sp < -SEGMENT_EPS) | (sp > 1.0 + SEGMENT_EPS)
    # Parallel: a hit only if the segment lies on the beam's line, at its nearest point.
    t0 = ax * dx + ay * dy
    t1 = bx * dx + by * dy
    on_line = ~(abs(cr_ad) > PARALLEL_EPS) & ~(max(t0, t1) < 0.0)
    t_par = max(min(t0, t1), 0.0) if on_line else math.inf
    return t_par if par else (math.inf if miss else t)


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _segment_reading(r, t, inside):
    """A beam's reading r after a segment hit at t (`_segment_hit`): the nearer of the two
    where the beam is `inside` the segment's interval; a select, no branch."""
    return t if (t < r) & inside else r


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _segment_run(k0, k1, ax, ay, bx, by, ex, ey, row, dir_x, dir_y):
    """Beams k0..k1-1 of `row` against one segment (`_segment_hit`'s arguments); selects
    only, so the run vectorizes."""
    for k in range(k0, k1):
        t = _segment_hit(ax, ay, bx, by, ex, ey, dir_x[k], dir_y[k])
        row[k] = _segment_reading(row[k], t, True)


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def segment_near(ax, ay, bx, by, rmax2):
    """Distance [m] from the origin to the segment a-b (relative to the origin), inf where
    it lies beyond range (squared distance over rmax2) or is not finite. The bounding box's
    distance first: it rejects most far segments before any division. The scan's one range
    rule for segments (the tests' exact judge applies it too)."""
    gx = max(min(ax, bx), -max(ax, bx), 0.0)
    gy = max(min(ay, by), -max(ay, by), 0.0)
    if not (gx * gx + gy * gy <= rmax2):  # also NaN segments
        return math.inf
    ex = bx - ax
    ey = by - ay
    l2 = ex * ex + ey * ey
    f = 0.0
    if l2 > 0.0:
        f = min(max(-(ax * ex + ay * ey) / l2, 0.0), 1.0)
    cx = ax + f * ex
    cy = ay + f * ey
    dist2 = cx * cx + cy * cy
    return math.sqrt(dist2) if dist2 <= rmax2 else math.inf


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def scan_segments(
    px, py, segments, range_max, th_red, scale, inv_n, margin, row, n_beams, dir_x, dir_y
):
    """Lower the n_beams readings of `row` (beams `dir_x`, `dir_y` of a robot at (px, py), as
    `start_scan` set them) to the wall / obstacle segments (S, 4) they hit.

    Each segment in range lowers each beam of its angular interval (every beam, up to
    `SEGMENT_ALL_BEAMS`) to its hit, a minimum: the order among segments and discs does
    not change a reading. (No occlusion test: in
    the vectorized loops it would save no work, and its rounding made a reading depend on
    that order where a beam's hit came out an ulp below the segment's nearest distance.)

    Up to `SEGMENT_ALL_BEAMS` beams, the loop runs over the whole of `row`: where the arrays
    are padded to whole SIMD registers with NaN beam directions (which hit nothing), it has
    no scalar remainder (36 beams: 4 of them cost 3x the other 32)."""
    n_seg = segments.shape[0]
    rmax2 = range_max * range_max
    for s in range(n_seg):
        ax = np.float64(segments[s, 0]) - px
        ay = np.float64(segments[s, 1]) - py
        bx = np.float64(segments[s, 2]) - px
        by = np.float64(segments[s, 3]) - py
        near = segment_near(ax, ay, bx, by, rmax2)
        if near == math.inf:
            continue
        ex = bx - ax
        ey = by - ay
        if n_beams <= SEGMENT_ALL_BEAMS:
            # every beam, no interval: a fixed count (a loop whose count varies from segment
            # to segment mispredicts its exits), and the test rejects the beams that miss
            for k in range(row.shape[0]):
                t = _segment_hit(ax, ay, bx, by, ex, ey, dir_x[k], dir_y[k])
                row[k] = _segment_reading(row[k], t, True)
            continue
        if near <= ON_SEGMENT_EPS:
            k = 0
            count = n_beams
        else:
            a0 = fast_atan2(ay, ax)
            delta = fast_atan2(by, bx) - a0
            if delta > math.pi:
                delta -= TWO_PI
            elif delta < -math.pi:
                delta += TWO_PI
            lo = a0 if delta >= 0.0 else a0 + delta
            u_lo = (lo - th_red) * scale
            k, count = _beam_range(
                u_lo - margin, u_lo + abs(delta) * scale + margin, n_beams, inv_n
            )
        # the beams k .. k + count - 1 modulo n_beams, in at most two runs
        end = k + count
        _segment_run(k, min(end, n_beams), ax, ay, bx, by, ex, ey, row, dir_x, dir_y)
        if end > n_beams:
            _segment_run(0, end - n_beams, ax, ay, bx, by, ex, ey, row, dir_x, dir_y)


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _disc_beams(qx, qy, cc, k, count, row, n_beams, dir_x, dir_y):
    """Disc of centre (qx, qy), cc = |q|^2 - r^2 > 0, on the beams k, k + 1, ... (count of
    them, count <= n_beams) modulo n_beams. Branch-free per beam (an occlusion test per beam
    was measured slower: it mispredicts, and the interval is a few beams)."""
    for _ in range(count):
        row[k] = min(row[k], _disc_hit(qx, qy, dir_x[k], dir_y[k], cc))
        k = k + 1 if k + 1 < n_beams else 0


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _wide_disc(qx, qy, cc, u, radius, scale, margin, row, n_beams, dir_x, dir_y, inv_n):
    """Disc of centre (qx, qy), cc = |q|^2 - r^2 > 0, centre direction u [beam units], on
    each beam of its angular interval. tan(asin(r/d)) = r / sqrt(d^2 - r^2) >= asin(r/d):
    a wider, cheaper half-angle."""
    w = radius / math.sqrt(cc) * scale + margin
    k, count = _beam_range(u - w, u + w, n_beams, inv_n)
    _disc_beams(qx, qy, cc, k, count, row, n_beams, dir_x, dir_y)


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _narrow_bound(radius, scale, margin, half_width):
    """cc = d^2 - r^2 above which a disc's culling interval, half-angle plus margin, is
    narrower than `half_width` beam spacings: r / sqrt(cc) * scale + margin < half_width.
    inf (no disc is that narrow) where the margin itself nears the bound (~100k+ beams)."""
    room = half_width - margin
    return (radius * scale / room) ** 2 if room > 0.5 * half_width else math.inf


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def scan_robot(
    pos,
    theta,
    segments,
    radius,
    range_min,
    range_max,
    cos_tab,
    sin_tab,
    b,
    i,
    row,
    dir_x,
    dir_y,
    cell_start,
    items,
    grid_f,
    grid_i,
):
    """Readings of robot i of world b, written into `row` (n_beams,), the robots visited
    through world b's grid (large worlds).

    pos (B, n, 2) [m], theta (B, n) [rad], segments (S, 4) [m], cos_tab / sin_tab
    (n_beams,) the cosines / sines of the beam offsets 2*pi*k/n_beams; dir_x, dir_y
    (n_beams,) float64 scratch, overwritten with this robot's beam unit vectors;
    cell_start, items, grid_f, grid_i: world b's grid from `build_grid`.
    """
    n_beams = cos_tab.shape[0]
    px = np.float64(pos[b, i, 0])
    py = np.float64(pos[b, i, 1])
    finite, th_red, scale, inv_n, margin = start_scan(
        px, py, np.float64(theta[b, i]), range_max, cos_tab, sin_tab, row, dir_x, dir_y
    )
    if not finite:
        return
    # The walls first: the readings they leave let `_cell_hidden` skip the cells behind them.
    scan_segments(
        px, py, segments, range_max, th_red, scale, inv_n, margin, row, n_beams, dir_x, dir_y
    )

    # --- other robots' discs -------------------------------------------------------------
    r2 = radius * radius
    reach = range_max + radius
    reach2 = reach * reach
    cc_narrow = _narrow_bound(radius, scale, margin, 0.5)
    nf = float(n_beams)
    # The grid's cells in rings of growing Chebyshev distance m around the robot's cell, so
    # that near discs lower the readings first; from ring 2 on, a cell every disc of which
    # lies behind what its beams already read (or beyond range) is skipped whole.
    nx = grid_i[0]
    ny = grid_i[1]
    x0 = grid_f[0]
    y0 = grid_f[1]
    h = grid_f[2]
    slack = grid_f[3]
    half_diag = h * SQRT_HALF + slack
    cx = min(max(int((px - x0) / h), 0), nx - 1) if nx > 1 else 0
    cy = min(max(int((py - y0) / h), 0), ny - 1) if ny > 1 else 0
    m_max = max(cx, nx - 1 - cx, cy, ny - 1 - cy)
    for m in range(m_max + 1):
        if m >= 2 and (m - 1) * h - slack >= reach:  # ring m is at least (m - 1) h away
            break
        for gy in range(max(cy - m, 0), min(cy + m, ny - 1) + 1):
            # the whole row of the ring at its top and bottom, its two ends in between
            step = 1 if (gy == cy - m) | (gy == cy + m) else 2 * m
            gx = cx - m - step
            while gx + step <= cx + m:  # (a while loop: a stepped range divides)
                gx += step
                if gx < 0 or gx >= nx:
                    continue
                c = gy * nx + gx
                first = cell_start[c]
                last = cell_start[c + 1]
                if first == last:
                    continue
                if m >= 2 and _cell_hidden(
                    x0 + (gx + 0.5) * h - px,
                    y0 + (gy + 0.5) * h - py,
                    half_diag,
                    row,
                    n_beams,
                    radius,
                    range_max,
                    th_red,
                    scale,
                    inv_n,
                    margin,
                ):
                    continue
                for q in range(first, last):
                    j = items[q]
                    if j == i:
                        continue
                    qx = np.float64(pos[b, j, 0]) - px
                    qy = np.float64(pos[b, j, 1]) - py
                    d2 = qx * qx + qy * qy
                    if not (d2 < reach2):  # also skips NaN neighbours
                        continue
                    cc = d2 - r2
                    if cc <= 0.0:
                        # Origin inside (or on) disc j: every ray hits at distance 0.
                        _fill(row, range_min)
                        return
                    u = (fast_atan2(qy, qx) - th_red) * scale
                    if cc > cc_narrow:
                        # Narrow disc: only the beam nearest to its centre direction can hit.
                        k = int(_nearest_beam(u, nf, inv_n))
                        row[k] = min(row[k], _disc_hit(qx, qy, dir_x[k], dir_y[k], cc))
                    else:
                        _wide_disc(
                            qx, qy, cc, u, radius, scale, margin, row, n_beams, dir_x, dir_y, inv_n
                        )

    _floor_readings(row, range_min)


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def scan_dense(
    theta,
    segments,
    radius,
    range_min,
    range_max,
    cos_tab,
    sin_tab,
    b,
    first,
    last,
    out,
    row,
    dir_x,
    dir_y,
    scratch,
):
    """Readings of robots first..last-1 of world b, written into out[b, first:last], every
    other robot of the world tested (small and mid-sized worlds), in passes without
    data-dependent branches; each robot's readings are built in `row` (n_beams,) first.

    Why the loop over a world's robots is in here: numba inlines a function (here into
    `_scan_range`) by binding its arguments to new variables, and every array so bound, and
    every member of the scratch tuple unpacked, takes and drops a reference count, an atomic
    add each that LLVM does not prune. Called once per robot, those were some forty atomics a
    robot, a fifth of the scan at n = 100; once per world they cost nothing. (As a call
    instead, it passed its dozen arguments and the tuple's ten arrays member by member for
    every robot, 7 % of the scan.)

    theta (B, n) [rad], segments (S, 4) [m], cos_tab / sin_tab (n_beams,) as in
    `scan_robot`, out (B, n, n_beams); row, dir_x, dir_y (n_beams,) float64 scratch;
    scratch: the (n,) arrays `_scan_range` allocates once per chunk, x and y (float64)
    already holding world b's robot positions, then t0, kf, u, cc (float64), two index lists
    (int64) and the x, y of each robot's nearest beam (float64), overwritten here.
    """
    xs, ys, t0, kf, us, ccs, listed, listed2, gx, gy = scratch
    n_beams = cos_tab.shape[0]
    n = xs.shape[0]
    for i in range(first, last):
        px = xs[i]
        py = ys[i]
        finite, th_red, scale, inv_n, margin = start_scan(
            px, py, np.float64(theta[b, i]), range_max, cos_tab, sin_tab, row, dir_x, dir_y
        )
        if finite:
            r2 = radius * radius
            reach = range_max + radius
            reach2 = reach * reach
            cc_narrow = _narrow_bound(radius, scale, margin, 0.5)
            cc_mid = _narrow_bound(radius, scale, margin, 1.5)
            # (the window needs at least its 7 beams)
            window = n_beams > 2 * WINDOW_HALF
            cc_window = (
                _narrow_bound(radius, scale, margin, WINDOW_HALF + 0.5) if window else math.inf
            )
            nf = float(n_beams)
            inf = math.inf
            # Pass 1 (SIMD): every robot's cc = d^2 - r^2 (inf if itself, out of reach or not
            # finite), centre direction u [beam units] and nearest beam.
            for j in range(n):
                qx = xs[j] - px
                qy = ys[j] - py
                d2 = qx * qx + qy * qy
                u = (fast_atan2(qy, qx) - th_red) * scale
                kf[j] = _nearest_beam(u, nf, inv_n)
                us[j] = u
                ccs[j] = d2 - r2 if (d2 < reach2) & (j != i) else inf
            # Pass 2: every robot on its nearest beam (all a narrow disc can reach), then into the
            # readings. The beam-direction lookup is a gather LLVM does not vectorize, so it is a
            # scalar loop of its own into contiguous arrays, and the test itself (a square root per
            # robot) runs in SIMD on them, which beats one scalar loop (docs/performance.md).
            for j in range(n):
                k = int(kf[j])
                gx[j] = dir_x[k]
                gy[j] = dir_y[k]
            for j in range(n):
                cc = ccs[j]
                t = _disc_hit(xs[j] - px, ys[j] - py, gx[j], gy[j], cc)
                t0[j] = t if cc < inf else inf
            m_mid = 0
            m_near = 0
            for j in range(n):
                k = int(kf[j])
                row[k] = min(row[k], t0[j])
                cc = ccs[j]
                wide = cc <= cc_narrow
                mid = wide & (cc > cc_mid)
                listed[m_mid] = j
                m_mid += mid
                listed2[m_near] = j
                m_near += wide & ~mid
            # Pass 3, the wide discs listed above, branch-free: those narrower than 1.5 spacings
            # (most of them) can reach only the beams kc - 1 and kc + 1 besides kc; those narrower
            # than 3.5 spacings (nearer, down to touching at 36 beams) only the 7 beams kc - 3 ..
            # kc + 3, tested all, a fixed count; the rest (overlapping the robot, or many beams)
            # beam by beam over their interval. Loops of a count that varies from disc to disc end
            # in a mispredicted branch each, which the fixed windows avoid.
            for q in range(m_mid):
                j = listed[q]
                qx = xs[j] - px
                qy = ys[j] - py
                cc = ccs[j]
                k = int(kf[j])
                k_lo = k - 1 if k > 0 else n_beams - 1
                k_hi = k + 1 if k + 1 < n_beams else 0
                row[k_lo] = min(row[k_lo], _disc_hit(qx, qy, dir_x[k_lo], dir_y[k_lo], cc))
                row[k_hi] = min(row[k_hi], _disc_hit(qx, qy, dir_x[k_hi], dir_y[k_hi], cc))
            inside = False
            for q in range(m_near):
                j = listed2[q]
                cc = ccs[j]
                if cc <= 0.0:
                    inside = True  # the ray origin in (or on) disc j: every ray hits at 0
                    break
                qx = xs[j] - px
                qy = ys[j] - py
                if cc > cc_window:
                    k0 = int(kf[j]) - WINDOW_HALF
                    for o in range(2 * WINDOW_HALF + 1):
                        # each index on its own (not k + 1 from the last): no chain between them
                        k = k0 + o
                        k = k + n_beams if k < 0 else k
                        k = k - n_beams if k >= n_beams else k
                        row[k] = min(row[k], _disc_hit(qx, qy, dir_x[k], dir_y[k], cc))
                else:
                    _wide_disc(
                        qx, qy, cc, us[j], radius, scale, margin, row, n_beams, dir_x, dir_y, inv_n
                    )
            if inside:
                _fill(row, range_min)
            else:
                # The walls last (a minimum, so the order does not matter).
                scan_segments(
                    px,
                    py,
                    segments,
                    range_max,
                    th_red,
                    scale,
                    inv_n,
                    margin,
                    row,
                    n_beams,
                    dir_x,
                    dir_y,
                )
                _floor_readings(row, range_min)
        for k in range(n_beams):
            out[b, i, k] = row[k]


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _scan_range(
    pos,
    theta,
    segments,
    radius,
    range_min,
    range_max,
    cos_tab,
    sin_tab,
    out,
    first,
    last,
    grid_min,
    occupancy,
):
    """Robots first..last-1 of the flattened (B * n) index, with one set of scratch arrays.
    Worlds of fewer than `grid_min` robots are scanned by `scan_dense` (positions copied into
    float64 arrays once per world the range touches); larger ones are binned into a grid
    (`build_grid`) once per world and scanned by `scan_robot`."""
    n = pos.shape[1]
    use_grid = n >= grid_min
    n_cells = GRID_MAX_SIDE * GRID_MAX_SIDE if use_grid else 1
    cell_start = np.empty(n_cells + 1, dtype=np.int64)
    cursor = np.empty(n_cells, dtype=np.int64)
    grid_f = np.zeros(4, dtype=np.float64)
    grid_i = np.ones(2, dtype=np.int64)
    m = 0 if use_grid else n  # the dense scan's scratch (scan_dense's docstring)
    m = simd_padded(m)  # NaN robots, which no beam sees
    xs = np.full(m, np.nan)
    ys = np.full(m, np.nan)
    scratch = (
        xs,
        ys,
        np.empty(m, dtype=np.float64),
        np.empty(m, dtype=np.float64),
        np.empty(m, dtype=np.float64),
        np.empty(m, dtype=np.float64),
        np.empty(m, dtype=np.int64),
        np.empty(m, dtype=np.int64),
        np.empty(m, dtype=np.float64),
        np.empty(m, dtype=np.float64),
    )
    items = np.empty(n, dtype=np.int64)
    n_beams = out.shape[2]
    # The robot's readings are built in float64 and copied out once: with a float32 ``out``
    # every read-compare-write of a reading would convert between float32 and float64. The
    # three beam arrays are padded to whole SIMD registers, the padding's directions NaN
    # (no hit), so the walls' loop over every beam has no scalar remainder.
    padded = simd_padded(n_beams)
    dir_x = np.full(padded, np.nan)
    dir_y = np.full(padded, np.nan)
    row = np.full(padded, range_max)
    for b in range(first // n, -(-last // n)):  # the worlds the range touches
        i0 = max(first - b * n, 0)
        i1 = min(last - b * n, n)
        if not use_grid:
            for j in range(n):
                xs[j] = pos[b, j, 0]
                ys[j] = pos[b, j, 1]
            scan_dense(
                theta,
                segments,
                radius,
                range_min,
                range_max,
                cos_tab,
                sin_tab,
                b,
                i0,
                i1,
                out,
                row,
                dir_x,
                dir_y,
                scratch,
            )
            continue
        build_grid(pos, b, occupancy, cell_start, cursor, items, grid_f, grid_i)
        for i in range(i0, i1):
            scan_robot(
                pos,
                theta,
                segments,
                radius,
                range_min,
                range_max,
                cos_tab,
                sin_tab,
                b,
                i,
                row,
                dir_x,
                dir_y,
                cell_start,
                items,
                grid_f,
                grid_i,
            )
            for k in range(n_beams):
                out[b, i, k] = row[k]


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def lidar_serial(
    pos, theta, segments, radius, range_min, range_max, cos_tab, sin_tab, out, grid_min, occupancy
):
    """All robots of all worlds on one thread: pos (B, n, 2), theta (B, n), segments (S, 4),
    cos_tab / sin_tab (K,), out (B, n, K) written in place; worlds of at least `grid_min`
    robots use the grid of about `occupancy` robots per cell."""
    _scan_range(
        pos,
        theta,
        segments,
        radius,
        range_min,
        range_max,
        cos_tab,
        sin_tab,
        out,
        0,
        pos.shape[0] * pos.shape[1],
        grid_min,
        occupancy,
    )


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", parallel=True)
def lidar_parallel(
    pos,
    theta,
    segments,
    radius,
    range_min,
    range_max,
    cos_tab,
    sin_tab,
    out,
    n_chunks,
    grid_min,
    occupancy,
):
    """Same as `lidar_serial`, the flattened B * n robots split into `n_chunks`
    contiguous chunks spread over numba's threads (so a single big world still uses every
    thread); each chunk allocates its scratch once."""
    total = pos.shape[0] * pos.shape[1]
    n_chunks = max(1, min(n_chunks, total))
    for c in nb.prange(n_chunks):
        _scan_range(
            pos,
            theta,
            segments,
            radius,
            range_min,
            range_max,
            cos_tab,
            sin_tab,
            out,
            c * total // n_chunks,
            (c + 1) * total // n_chunks,
            grid_min,
            occupancy,
        )
