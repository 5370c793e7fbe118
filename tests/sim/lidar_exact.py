"""The exact judge of the numba LiDAR: every beam against every object, no culling, in the
kernels' own arithmetic.

`lidar_reference` is the judge of the semantics (plain Python, its own formulas, compared to
a tolerance). This one is the judge of the culling: it runs the very ray tests the kernels
run (`_lidar_kernels._disc_hit`, `_segment_hit`, the beam directions of `start_scan`) on
every (beam, object) pair, so that whatever the kernels skip (beams outside an object's
interval, discs on beams their angle rules out, cells of the grid) must not change a
reading: the kernels' readings must equal these bit for bit. Only their two range rules are
the kernels' own: a disc whose centre lies range_max + r or farther is out of range, and a
segment beyond range by `segment_near` (an exact hit there reads at least range_max, but
rounding may put it an ulp below). It lives with the tests because nothing in the package
runs it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flockzoo.sim import _lidar_kernels as _k
from flockzoo.sim.lidar import beam_table


@nb.njit(cache=False)
def _unculled(pos, theta, segments, radius, range_min, range_max, cos_tab, sin_tab, out):
    n_worlds, n, n_beams = out.shape
    row = np.empty(n_beams)
    dir_x = np.empty(n_beams)
    dir_y = np.empty(n_beams)
    r2 = radius * radius
    reach = range_max + radius
    reach2 = reach * reach
    rmax2 = range_max * range_max
    for b in range(n_worlds):
        for i in range(n):
            px = np.float64(pos[b, i, 0])
            py = np.float64(pos[b, i, 1])
            finite = _k.start_scan(
                px, py, np.float64(theta[b, i]), range_max, cos_tab, sin_tab, row, dir_x, dir_y
            )[0]
            inside = False
            if finite:
                for j in range(n):
                    qx = np.float64(pos[b, j, 0]) - px
                    qy = np.float64(pos[b, j, 1]) - py
                    d2 = qx * qx + qy * qy
                    cc = d2 - r2
                    if j == i or not (d2 < reach2):  # out of range, or not finite
                        continue
                    if cc <= 0.0:
                        inside = True
                        break
                    for k in range(n_beams):
                        row[k] = min(row[k], _k._disc_hit(qx, qy, dir_x[k], dir_y[k], cc))
                for s in range(segments.shape[0]):
                    ax = np.float64(segments[s, 0]) - px
                    ay = np.float64(segments[s, 1]) - py
                    bx = np.float64(segments[s, 2]) - px
                    by = np.float64(segments[s, 3]) - py
                    if _k.segment_near(ax, ay, bx, by, rmax2) == math.inf:
                        continue
                    for k in range(n_beams):
                        t = _k._segment_hit(ax, ay, bx, by, bx - ax, by - ay, dir_x[k], dir_y[k])
                        if t < row[k]:
                            row[k] = t
                if inside:
                    _k._fill(row, range_min)
                else:
                    _k._floor_readings(row, range_min)
            for k in range(n_beams):
                out[b, i, k] = row[k]


def lidar_unculled(
    pos: np.ndarray,
    theta: np.ndarray,
    segments: np.ndarray,
    radius: float,
    n_beams: int,
    range_min: float,
    range_max: float,
) -> np.ndarray:
    """(B, n, n_beams) readings, dtype of `pos`, as `lidar_numba` defines them, by testing
    every beam against every other robot's disc and every segment."""
    pos = np.ascontiguousarray(pos)
    out = np.empty((*pos.shape[:2], n_beams), dtype=pos.dtype)
    cos_tab, sin_tab = beam_table(n_beams)
    _unculled(
        pos,
        np.ascontiguousarray(theta, dtype=pos.dtype),
        np.ascontiguousarray(segments, dtype=pos.dtype).reshape(-1, 4),
        float(radius),
        float(range_min),
        float(range_max),
        cos_tab,
        sin_tab,
        out,
    )
    return out
