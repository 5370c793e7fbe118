"""2-D LiDAR ray casting for B batched worlds of n disc robots among wall segments.

This is part of the world's physics (it only reads poses and geometry), so it lives in
`flockzoo.sim` and imports nothing from the RL stack. The task layer normalizes and adds
noise / dropout to the raw ranges returned here.

Semantics (every backend implements exactly this):

- Robot i of world b sits at `pos[b, i]` [m] with heading `theta[b, i]` [rad] and is a disc
  of radius `radius` [m].
- Beam k of a robot points at `theta + 2*pi*k / n_beams`: beam 0 along the heading, then
  counter-clockwise. Rays start at the robot's centre (the LDS-01 sits on the axis).
- A reading is the distance from the centre to the first hit among every segment of
  `segments` (shared by all worlds) and the disc of every *other* robot of the same world.
  No hit within `range_max` reads `range_max`; readings are clipped to
  `[range_min, range_max]`. A ray origin inside another robot's disc (which the dynamics
  never allow) hits it at distance 0, i.e. reads `range_min` on every beam.
- A robot whose own pose is not finite reads NaN in the numba backend; other backends do not
  guard against non-finite input. The simulation core validates state before it gets here.

Backends:

| backend | what |
|---|---|
| `lidar_reference` | plain Python loops, obviously correct; the judge used by the tests |
| `lidar_torch` | fully vectorized torch, any device (the CUDA path), in chunks of worlds |
| `lidar_numba` | compiled CPU kernel with object and beam culling (the fast CPU path) |
| `cast_lidar` | dispatcher on torch tensors: numba on CPU, torch on CUDA |

`lidar_torch` works in chunks of worlds because its memory grows as
B * n * n_beams * max(n, S).

All outputs have shape (B, n, n_beams) and the dtype of `pos` (float32 or float64).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch

from flockzoo.sim import _lidar_kernels as _k
from flockzoo.sim._parallel import parallel_allowed, parallel_threads

if TYPE_CHECKING:
    from flockzoo.config import FlockConfig

__all__ = [
    "LIDAR_BACKENDS",
    "LidarSpec",
    "cast_lidar",
    "lidar_numba",
    "lidar_numba_unchecked",
    "lidar_reference",
    "lidar_torch",
]

LIDAR_BACKENDS: tuple[str, ...] = ("auto", "numba", "torch", "reference")
"""Valid values of `cast_lidar(backend=...)`."""


class LidarSpec(NamedTuple):
    """The sensor every backend scans with: body radius [m], beams per robot, reading limits
    [m]. The field names are the public functions' argument names, so
    `cast_lidar(pos, theta, segments, **spec._asdict())` passes them by name."""

    radius: float
    n_beams: int
    range_min: float
    range_max: float

    @classmethod
    def from_config(cls, config: FlockConfig) -> LidarSpec:
        """The LiDAR of a [`FlockConfig`][flockzoo.config.FlockConfig] (types fixed)."""
        return cls.of(
            config.robot_radius, config.lidar_beams, config.lidar_range_min, config.lidar_range_max
        )

    @classmethod
    def of(cls, radius: float, n_beams: int, range_min: float, range_max: float) -> LidarSpec:
        """A spec from already-checked values, cast to float / int."""
        return cls(float(radius), int(n_beams), float(range_min), float(range_max))


PARALLEL_MIN_WORK = 3000
"""`lidar_numba` runs its multi-threaded kernel when B * n * (n + S) reaches this many
robot-object pairs (and numba has more than one thread). Below it, waking the thread pool
costs more than the work: the threshold sits at twice the break-even (36 beams, 2 threads;
docs/performance.md), a margin for a busy machine, where a descheduled worker thread can stall
the parallel kernel for a scheduler time slice. `benchmarks/bench_lidar.py` shows both."""

CHUNKS_PER_THREAD = 4
"""The parallel kernel splits the B * n robots into this many contiguous chunks per numba
thread, each allocating its small scratch once. A scheduler that balances work (TBB) can then
even out robots of unequal cost (a flock's edge sees more open space than its interior);
numba's OpenMP and workqueue layers split the chunks statically."""

GRID_MIN_ROBOTS = 256
"""`lidar_numba` bins the robots of a world into a uniform grid (cell lists) when it has at
least this many, visits the cells nearest first around each robot and skips a cell whose every
disc lies behind what its beams already read, or beyond range; smaller worlds go through the
dense, branch-free passes of `_lidar_kernels.scan_dense`, which test every robot. Below it
the dense scan is the faster (a flock no wider than the range leaves the grid few cells to
skip); by n = 400, where a flock grows wider than the range and the grid skips whole cells,
the two are even (docs/performance.md)."""

GRID_OCCUPANCY = 10.0
"""Robots per grid cell the grid is sized for (on the robots' bounding box)."""

TORCH_CHUNK_ELEMENTS = 1 << 23
"""Upper bound on the elements of one (worlds, n, n_beams, objects) temporary in
`lidar_torch` (8M: a few such temporaries, about 0.3 GB in float64, are alive at once);
worlds are processed in chunks that respect it, bounding peak memory on large batches."""

_FLOAT_NP = (np.float32, np.float64)
_FLOAT_TORCH = (torch.float32, torch.float64)


# ---------------------------------------------------------------------------------------------
# validation (shared by every backend)
# ---------------------------------------------------------------------------------------------


def _check_inputs(
    pos: Any,
    theta: Any,
    segments: Any,
    radius: float,
    n_beams: int,
    range_min: float,
    range_max: float,
) -> None:
    """Raise ValueError unless pos is (B, n, 2), theta (B, n), segments (S, 4) and the scalars
    are sane. Works on numpy arrays and torch tensors alike (only `.shape` is read)."""
    p_shape = tuple(pos.shape)
    if len(p_shape) != 3 or p_shape[2] != 2:
        raise ValueError(f"pos must have shape (B, n, 2) [m], got {p_shape}")
    t_shape = tuple(theta.shape)
    if t_shape != p_shape[:2]:
        raise ValueError(
            f"theta must have shape (B, n) = {p_shape[:2]} matching pos, got {t_shape}"
        )
    s_shape = tuple(segments.shape)
    if len(s_shape) != 2 or s_shape[1] != 4:
        raise ValueError(f"segments must have shape (S, 4) rows [x0, y0, x1, y1], got {s_shape}")
    if isinstance(n_beams, bool) or not isinstance(n_beams, (int, np.integer)) or n_beams < 1:
        raise ValueError(f"n_beams must be a positive int, got {n_beams!r}")
    if not (math.isfinite(radius) and radius >= 0.0):
        raise ValueError(f"radius must be finite and >= 0 [m], got {radius!r}")
    if not (
        math.isfinite(range_min) and math.isfinite(range_max) and 0.0 <= range_min <= range_max
    ):
        raise ValueError(
            "need finite 0 <= range_min <= range_max [m], "
            f"got range_min={range_min!r}, range_max={range_max!r}"
        )


def _check_dtype(dtype: Any, allowed: tuple, what: str) -> None:
    """Raise ValueError unless `dtype` (numpy or torch) is one of the two float types
    `allowed`: the kernels are compiled for, and the outputs promised in, those only."""
    if dtype not in allowed:
        raise ValueError(f"{what} must be float32 or float64, got {dtype}")


# ---------------------------------------------------------------------------------------------
# reference: plain loops
# ---------------------------------------------------------------------------------------------


def _ray_disc(
    ox: float, oy: float, dx: float, dy: float, cx: float, cy: float, radius: float
) -> float:
    """Distance along the unit ray (ox, oy) + t (dx, dy), t >= 0, to the disc of centre
    (cx, cy); inf on a miss, 0 when the origin is inside or on the disc."""
    qx, qy = cx - ox, cy - oy
    cc = qx * qx + qy * qy - radius * radius
    if cc <= 0.0:
        return 0.0
    bb = qx * dx + qy * dy
    disc = bb * bb - cc
    if bb <= 0.0 or disc < 0.0:
        return math.inf
    return cc / (bb + math.sqrt(disc))  # = bb - sqrt(disc), without cancellation


def _ray_segment(
    ox: float, oy: float, dx: float, dy: float, x0: float, y0: float, x1: float, y1: float
) -> float:
    """Distance along the unit ray (ox, oy) + t (dx, dy), t >= 0, to segment (x0, y0)-(x1, y1);
    inf on a miss. A segment lying on the ray's line is hit at its nearest point."""
    ax, ay = x0 - ox, y0 - oy
    bx, by = x1 - ox, y1 - oy
    ex, ey = bx - ax, by - ay
    denom = dx * ey - dy * ex
    cr_ad = ax * dy - ay * dx
    if abs(denom) <= _k.PARALLEL_EPS:
        if abs(cr_ad) > _k.PARALLEL_EPS:
            return math.inf
        t0, t1 = ax * dx + ay * dy, bx * dx + by * dy
        if max(t0, t1) < 0.0:
            return math.inf
        return max(min(t0, t1), 0.0)
    t = (ax * ey - ay * ex) / denom
    s = cr_ad / denom
    if t < 0.0 or s < -_k.SEGMENT_EPS or s > 1.0 + _k.SEGMENT_EPS:
        return math.inf
    return t


def lidar_reference(
    pos: np.ndarray,
    theta: np.ndarray,
    segments: np.ndarray,
    radius: float,
    n_beams: int,
    range_min: float,
    range_max: float,
) -> np.ndarray:
    """LiDAR ranges by brute force: every beam against every segment and every other robot.

    Args:
        pos: (B, n, 2) robot centres [m].
        theta: (B, n) headings [rad].
        segments: (S, 4) wall/obstacle edges [x0, y0, x1, y1] [m], shared by all worlds.
        radius: robot body radius [m].
        n_beams: beams per robot, evenly spaced over 360 degrees from the heading, CCW.
        range_min, range_max: reading limits [m].

    Returns:
        (B, n, n_beams) ranges [m] in [range_min, range_max], dtype of `pos`.

    Why: the slow, obviously-correct judge that the fast backends are tested against. Python
    floats (float64) throughout, whatever the input dtype.
    """
    pos = np.asarray(pos)
    theta = np.asarray(theta)
    segments = np.asarray(segments)
    _check_inputs(pos, theta, segments, radius, n_beams, range_min, range_max)
    out_dtype = pos.dtype if pos.dtype in _FLOAT_NP else np.dtype(np.float64)
    n_worlds, n, _ = pos.shape
    out = np.empty((n_worlds, n, n_beams), dtype=out_dtype)
    segs = [tuple(float(v) for v in row) for row in segments]
    for b in range(n_worlds):
        for i in range(n):
            ox, oy = float(pos[b, i, 0]), float(pos[b, i, 1])
            for k in range(n_beams):
                angle = float(theta[b, i]) + 2.0 * math.pi * k / n_beams
                dx, dy = math.cos(angle), math.sin(angle)
                best = range_max
                for j in range(n):
                    if j != i:
                        t = _ray_disc(
                            ox, oy, dx, dy, float(pos[b, j, 0]), float(pos[b, j, 1]), radius
                        )
                        best = min(best, t)
                for x0, y0, x1, y1 in segs:
                    best = min(best, _ray_segment(ox, oy, dx, dy, x0, y0, x1, y1))
                out[b, i, k] = min(max(best, range_min), range_max)
    return out


# ---------------------------------------------------------------------------------------------
# torch: dense and vectorized
# ---------------------------------------------------------------------------------------------


def _torch_chunk(
    pos: torch.Tensor, theta: torch.Tensor, segments: torch.Tensor, spec: LidarSpec
) -> torch.Tensor:
    """Dense ranges for a chunk of worlds: pos (b, n, 2), theta (b, n) -> (b, n, n_beams)."""
    radius, n_beams, range_min, range_max = (
        spec.radius,
        spec.n_beams,
        spec.range_min,
        spec.range_max,
    )
    n = pos.shape[1]
    offsets = torch.arange(n_beams, dtype=pos.dtype, device=pos.device) * (2.0 * math.pi / n_beams)
    angle = theta[..., None] + offsets  # (b, n, K)
    dx = torch.cos(angle)
    dy = torch.sin(angle)
    best = torch.full_like(angle, range_max)

    # Other robots: q[b, i, j] = pos_j - pos_i; ray/disc quadratic per (beam, j).
    q = pos[:, None, :, :] - pos[:, :, None, :]  # (b, n, n, 2)
    cc = (q * q).sum(-1) - radius * radius  # (b, n, n)
    bb = dx[..., None] * q[:, :, None, :, 0] + dy[..., None] * q[:, :, None, :, 1]  # (b,n,K,n)
    disc = bb * bb - cc[:, :, None, :]
    t = cc[:, :, None, :] / (bb + torch.sqrt(disc.clamp_min(0.0)))
    t = torch.where((bb > 0.0) & (disc >= 0.0), t, math.inf)
    t = torch.where(cc[:, :, None, :] <= 0.0, 0.0, t)  # origin inside disc
    itself = torch.eye(n, dtype=torch.bool, device=pos.device)[None, :, None, :]
    t = torch.where(itself, math.inf, t)
    best = torch.minimum(best, t.amin(-1))
    del q, bb, disc, t

    if segments.shape[0] > 0:
        a = segments[:, :2] - pos[:, :, None, :]  # (b, n, S, 2)
        e = segments[:, 2:] - segments[:, :2]  # (S, 2)
        ax, ay = a[..., 0][:, :, None, :], a[..., 1][:, :, None, :]  # (b, n, 1, S)
        ex, ey = e[:, 0], e[:, 1]
        dxs, dys = dx[..., None], dy[..., None]  # (b, n, K, 1)
        denom = dxs * ey - dys * ex  # (b, n, K, S)
        cr_ad = ax * dys - ay * dxs
        cr_ae = ax * ey - ay * ex
        par = denom.abs() <= _k.PARALLEL_EPS
        safe = torch.where(par, 1.0, denom)
        t = cr_ae / safe
        s = cr_ad / safe
        hit = (~par) & (t >= 0.0) & (s >= -_k.SEGMENT_EPS) & (s <= 1.0 + _k.SEGMENT_EPS)
        # Parallel beams hit only a segment lying on their line, at its nearest point.
        t0 = ax * dxs + ay * dys
        t1 = (ax + ex) * dxs + (ay + ey) * dys
        collinear = par & (cr_ad.abs() <= _k.PARALLEL_EPS) & (torch.maximum(t0, t1) >= 0.0)
        t_col = torch.minimum(t0, t1).clamp_min(0.0)
        t = torch.where(hit, t, torch.where(collinear, t_col, math.inf))
        best = torch.minimum(best, t.amin(-1))

    return best.clamp(range_min, range_max)


def lidar_torch(
    pos: torch.Tensor,
    theta: torch.Tensor,
    segments: torch.Tensor,
    radius: float,
    n_beams: int,
    range_min: float,
    range_max: float,
) -> torch.Tensor:
    """LiDAR ranges in dense vectorized torch: every beam x every segment and other robot.

    Args:
        pos: (B, n, 2) robot centres [m], float32 or float64, any device.
        theta: (B, n) headings [rad]; cast to pos's dtype and device.
        segments: (S, 4) wall/obstacle edges [x0, y0, x1, y1] [m] shared by all worlds; S may
            be 0. Cast to pos's dtype and device.
        radius: robot body radius [m].
        n_beams: beams per robot, evenly spaced over 360 degrees from the heading, CCW.
        range_min, range_max: reading limits [m].

    Returns:
        (B, n, n_beams) ranges [m] in [range_min, range_max], dtype and device of `pos`.

    Why: the GPU path. There are no Python loops over robots or beams; worlds are processed
    in chunks so that no (worlds, n, n_beams, n) temporary exceeds `TORCH_CHUNK_ELEMENTS`.
    Not differentiable in any useful sense (ranges are piecewise), and not meant to be.
    """
    _check_inputs(pos, theta, segments, radius, n_beams, range_min, range_max)
    _check_dtype(pos.dtype, _FLOAT_TORCH, "pos")
    return _lidar_torch(pos, theta, segments, LidarSpec.of(radius, n_beams, range_min, range_max))


def _lidar_torch(
    pos: torch.Tensor, theta: torch.Tensor, segments: torch.Tensor, spec: LidarSpec
) -> torch.Tensor:
    """`lidar_torch` without validation (inputs already checked)."""
    theta = theta.to(dtype=pos.dtype, device=pos.device)
    segments = segments.to(dtype=pos.dtype, device=pos.device)
    n_worlds, n, _ = pos.shape
    if n_worlds == 0 or n == 0:
        return pos.new_empty((n_worlds, n, spec.n_beams))
    per_world = n * spec.n_beams * max(n, segments.shape[0], 1)
    chunk = max(1, TORCH_CHUNK_ELEMENTS // per_world)
    with torch.no_grad():
        if chunk >= n_worlds:
            return _torch_chunk(pos, theta, segments, spec)
        parts = [
            _torch_chunk(pos[s : s + chunk], theta[s : s + chunk], segments, spec)
            for s in range(0, n_worlds, chunk)
        ]
        return torch.cat(parts, dim=0)


# ---------------------------------------------------------------------------------------------
# numba: culled compiled kernel
# ---------------------------------------------------------------------------------------------


@lru_cache(maxsize=64)
def beam_table(n_beams: int) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin (n_beams,) float64 of the beam offsets 2*pi*k/n_beams, built once per K."""
    offsets = 2.0 * math.pi * np.arange(n_beams) / n_beams
    return np.cos(offsets), np.sin(offsets)


def lidar_numba(
    pos: np.ndarray,
    theta: np.ndarray,
    segments: np.ndarray,
    radius: float,
    n_beams: int,
    range_min: float,
    range_max: float,
    out: np.ndarray | None = None,
    *,
    parallel: bool | None = None,
) -> np.ndarray:
    """LiDAR ranges from the compiled, culled CPU kernel.

    Args:
        pos: (B, n, 2) robot centres [m], float32 or float64.
        theta: (B, n) headings [rad]; converted to pos's dtype (no copy when it already is).
        segments: (S, 4) wall/obstacle edges [x0, y0, x1, y1] [m] shared by all worlds; S may
            be 0. Converted to pos's dtype.
        radius: robot body radius [m].
        n_beams: beams per robot, evenly spaced over 360 degrees from the heading, CCW.
        range_min, range_max: reading limits [m].
        out: optional C-contiguous (B, n, n_beams) array of pos's dtype to write into, so a
            simulation loop can reuse one buffer.
        parallel: force the multi-threaded (True) or single-threaded (False) kernel; None
            picks by problem size (see `PARALLEL_MIN_WORK`). On a machine whose cores are
            already busy (several collectors, other jobs), a parallel call waits for its
            slowest thread and can take a scheduler time slice (~10 ms); pass False, or
            `numba.set_num_threads(1)` per process, there. A process forked from one whose
            numba threads are GNU OpenMP ones always runs the serial kernel, since OpenMP
            would kill it (see `flockzoo/sim/_parallel.py`).

    Returns:
        (B, n, n_beams) ranges [m] in [range_min, range_max], dtype of `pos` (`out` if
        given).

    Why: per robot the kernel drops segments and robots out of range, tests each remaining
    object only on the beams its angular extent covers, and in large worlds skips the grid
    cells hidden behind nearer hits; that is far less work than the dense
    B * n * n_beams * (n + S) tests of `lidar_torch`.
    """
    pos = np.asarray(pos)
    _check_inputs(pos, theta, segments, radius, n_beams, range_min, range_max)
    _check_dtype(pos.dtype, _FLOAT_NP, "pos")
    return lidar_numba_unchecked(
        pos, theta, segments, LidarSpec.of(radius, n_beams, range_min, range_max), out, parallel
    )


def scans_in_parallel(n_worlds: int, n: int, n_segments: int) -> bool:
    """Whether the compiled LiDAR of B = `n_worlds` worlds of `n` robots and `n_segments`
    walls runs on numba's threads (`PARALLEL_MIN_WORK`, and more than one thread allowed)."""
    return n_worlds * n * (n + n_segments) >= PARALLEL_MIN_WORK and parallel_threads() > 1


def lidar_numba_unchecked(
    pos: np.ndarray,
    theta: Any,
    segments: Any,
    spec: LidarSpec,
    out: np.ndarray | None = None,
    parallel: bool | None = None,
) -> np.ndarray:
    """`lidar_numba` without validation of shapes and scalars, for callers whose arrays are
    valid by construction (the batched `World` on the numba backend, every step)."""
    radius, n_beams, range_min, range_max = (
        spec.radius,
        spec.n_beams,
        spec.range_min,
        spec.range_max,
    )
    dtype = pos.dtype
    pos = np.ascontiguousarray(pos)
    theta = np.ascontiguousarray(theta, dtype=dtype)
    segments = np.ascontiguousarray(segments, dtype=dtype)
    n_worlds, n, _ = pos.shape
    shape = (n_worlds, n, n_beams)
    if out is None:
        out = np.empty(shape, dtype=dtype)
    elif out.shape != shape or out.dtype != dtype or not out.flags.c_contiguous:
        raise ValueError(
            f"out must be a C-contiguous {dtype} array of shape {shape}, "
            f"got {out.dtype} {out.shape}"
        )
    if not parallel_allowed():  # a fork child of a GNU OpenMP process (sim/_parallel.py)
        parallel = False
    elif parallel is None:
        parallel = scans_in_parallel(n_worlds, n, segments.shape[0])
    cos_tab, sin_tab = beam_table(n_beams)
    if parallel:
        _k.lidar_parallel(
            pos,
            theta,
            segments,
            radius,
            range_min,
            range_max,
            cos_tab,
            sin_tab,
            out,
            CHUNKS_PER_THREAD * parallel_threads(),
            GRID_MIN_ROBOTS,
            GRID_OCCUPANCY,
        )
    else:
        _k.lidar_serial(
            pos,
            theta,
            segments,
            radius,
            range_min,
            range_max,
            cos_tab,
            sin_tab,
            out,
            GRID_MIN_ROBOTS,
            GRID_OCCUPANCY,
        )
    return out


# ---------------------------------------------------------------------------------------------
# dispatcher
# ---------------------------------------------------------------------------------------------


def cast_lidar(
    pos: torch.Tensor,
    theta: torch.Tensor,
    segments: torch.Tensor,
    radius: float,
    n_beams: int,
    range_min: float,
    range_max: float,
    backend: str = "auto",
) -> torch.Tensor:
    """LiDAR ranges of B batched worlds, computed by the best backend for the tensors' device.

    Args:
        pos: (B, n, 2) robot centres [m], float32 or float64 tensor.
        theta: (B, n) headings [rad].
        segments: (S, 4) wall/obstacle edges [x0, y0, x1, y1] [m] shared by all worlds.
        radius: robot body radius [m].
        n_beams: beams per robot, evenly spaced over 360 degrees from the heading, CCW.
        range_min, range_max: reading limits [m].
        backend: "auto" (numba for CPU tensors, torch otherwise), "numba", "torch" or
            "reference". "numba" / "reference" on a non-CPU tensor round-trip through the CPU.

    Returns:
        (B, n, n_beams) ranges [m] in [range_min, range_max], dtype and device of `pos`.

    Why: the simulation core holds torch tensors. On CPU the numba kernel is much faster and
    shares memory with the tensors (`.numpy()` / `torch.from_numpy`, no copies for
    contiguous inputs); on CUDA the vectorized torch code keeps everything on the device.
    """
    if backend not in LIDAR_BACKENDS:
        raise ValueError(f"unknown LiDAR backend {backend!r}; valid: {', '.join(LIDAR_BACKENDS)}")
    _check_inputs(pos, theta, segments, radius, n_beams, range_min, range_max)
    _check_dtype(pos.dtype, _FLOAT_TORCH, "pos")
    spec = LidarSpec.of(radius, n_beams, range_min, range_max)
    if backend == "auto":
        backend = "numba" if pos.device.type == "cpu" else "torch"
    if backend == "torch":
        return _lidar_torch(pos, theta, segments, spec)

    on_cpu = pos.is_cpu
    pos_np = _to_numpy(pos)
    args = (
        pos_np,
        _to_numpy(theta).astype(pos_np.dtype, copy=False),
        _to_numpy(segments).astype(pos_np.dtype, copy=False),
    )
    if backend == "numba":
        result = lidar_numba_unchecked(*args, spec)
    else:
        result = lidar_reference(*args, **spec._asdict())
    out = torch.from_numpy(result)
    return out if on_cpu else out.to(pos.device)


def _to_numpy(x: torch.Tensor) -> np.ndarray:
    """A numpy view of x, or a CPU copy when x lives on another device or requires grad.

    Why the try: checking the device and the grad flag first would be torch calls, each a
    real share of a 9-robot scan, and `.numpy()` already refuses exactly the cases that need a
    copy.
    """
    try:
        return x.numpy()
    except (RuntimeError, TypeError):
        return x.detach().cpu().numpy()
