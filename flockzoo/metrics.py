"""Flocking metrics (docs/environment.md, "Infos (metrics)"), as pure batched functions.

One module serves the env `infos`, evaluation and the benchmarks, so every number that
flockzoo reports about a flock is computed in exactly one place. Conventions:

* Inputs are torch tensors, batch (world) dimension first: positions `pos` are `(B, n, 2)`
  in metres, headings `theta` and path tangent directions `path_angle` are `(B, n)` in
  radians. Every function checks the shapes it documents and raises `ValueError` otherwise.
* Outputs are per world, `(B,)` (or `(B, n)` for per-robot values), on the input's device
  and with the input's floating dtype. Nothing loops over robots in Python.
* A flock of one robot is valid: its cohesion is 0, its group area 0 and its minimum
  inter-robot distance `+inf` (there is no other robot).

Which metric lives where:

| metric | where |
|---|---|
| alignment A | [`alignment`][flockzoo.metrics.alignment] |
| alignment per robot | [`alignment_per_robot`][flockzoo.metrics.alignment_per_robot] |
| polarization P | [`polarization`][flockzoo.metrics.polarization] |
| group area (convex hull) | [`group_area`][flockzoo.metrics.group_area] |
| cohesion | [`cohesion`][flockzoo.metrics.cohesion] (and [`centroid`][flockzoo.metrics.centroid]) |
| min inter-robot distance | [`min_pairwise_distance`][flockzoo.metrics.min_pairwise_distance] |
| distance travelled | sum of [`step_length`][flockzoo.metrics.step_length] over an episode |
| collisions per step | counted by the simulation core (contacts are physics events) |
| progress along the path | computed by the task from the path geometry |
| navigation time to the goal | counted by evaluation from the episode end |

[`flock_metrics`][flockzoo.metrics.flock_metrics] bundles the five per-step flock-shape numbers into
one [`FlockMetrics`][flockzoo.metrics.FlockMetrics] dict so the env fills its `infos` with a single
call.
"""

from __future__ import annotations

from typing import TypedDict

import numba
import numpy as np
import torch
from torch import Tensor

from flockzoo.sim._jit import ready

__all__ = [
    "FlockMetrics",
    "alignment",
    "alignment_per_robot",
    "centroid",
    "cohesion",
    "flock_metrics",
    "group_area",
    "min_pairwise_distance",
    "polarization",
    "step_length",
]


# --------------------------------------------------------------------------------------------
# shape checks
# --------------------------------------------------------------------------------------------


def _check_angles(name: str, x: Tensor) -> None:
    """Require a floating `(B, n)` tensor with `n >= 1`."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 2 or x.shape[1] < 1:
        raise ValueError(f"{name} must have shape (B, n) with n >= 1, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating tensor, got {x.dtype}")


def _check_pos(name: str, x: Tensor) -> None:
    """Require a floating `(B, n, 2)` tensor with `n >= 1`."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 3 or x.shape[2] != 2 or x.shape[1] < 1:
        raise ValueError(f"{name} must have shape (B, n, 2) with n >= 1, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating tensor, got {x.dtype}")


def _check_same(name_a: str, a: Tensor, name_b: str, b: Tensor) -> None:
    if a.shape != b.shape:
        raise ValueError(
            f"{name_a} and {name_b} must have the same shape, "
            f"got {tuple(a.shape)} and {tuple(b.shape)}"
        )


def _to_host(pos: Tensor) -> np.ndarray:
    """`(B, n, 2)` tensor -> contiguous float64 numpy copy for the compiled kernels."""
    return np.ascontiguousarray(pos.detach().to(device="cpu", dtype=torch.float64).numpy())


def _from_host(values: np.ndarray, like: Tensor) -> Tensor:
    """Kernel result `(B,)` -> tensor on `like`'s device with its dtype."""
    return torch.from_numpy(values).to(device=like.device, dtype=like.dtype)


# --------------------------------------------------------------------------------------------
# heading metrics
# --------------------------------------------------------------------------------------------


def alignment_per_robot(theta: Tensor, path_angle: Tensor) -> Tensor:
    """Per-robot alignment `a_i = cos(theta_i - path_angle_i)` (docs/environment.md).

    It measures how well each robot heads along the navigation path: 1 when it moves along
    the path tangent at its nearest path point, 0 across it, -1 backwards. The reward's
    `(beta / n) * sum_i a_i` term and the per-agent reward option use it.

    Args:
        theta: `(B, n)` robot headings [rad].
        path_angle: `(B, n)` path tangent direction at each robot's nearest path point [rad].

    Returns:
        `(B, n)` values in `[-1, 1]`.
    """
    _check_angles("theta", theta)
    _check_angles("path_angle", path_angle)
    _check_same("theta", theta, "path_angle", path_angle)
    return torch.cos(theta - path_angle)  # (B, n)


def alignment(theta: Tensor, path_angle: Tensor) -> Tensor:
    """Flock alignment `A = (1/n) sum_i cos(theta_i - path_angle_i)` (docs/environment.md).

    The paper's alignment with the path, reference value `A_r = 1`: the reward's alignment
    term grows as `A_r - A` shrinks. Unlike [`polarization`][flockzoo.metrics.polarization], a flock
    that is perfectly ordered but heads the wrong way scores -1.

    Args:
        theta: `(B, n)` robot headings [rad].
        path_angle: `(B, n)` path tangent directions [rad].

    Returns:
        `(B,)` values in `[-1, 1]`.
    """
    return alignment_per_robot(theta, path_angle).mean(dim=1)  # (B,)


def polarization(theta: Tensor) -> Tensor:
    """Polarization `P = || (1/n) sum_i (cos theta_i, sin theta_i) ||` (docs/environment.md).

    The classical order parameter of collective motion (Vicsek): 1 when all robots share
    one heading, whichever it is, and close to 0 for random or opposed headings. It measures
    internal order independently of the path, so it compares learned and hand-tuned flocking
    (boids, Vicsek) on equal terms.

    Args:
        theta: `(B, n)` robot headings [rad].

    Returns:
        `(B,)` values in `[0, 1]`.
    """
    _check_angles("theta", theta)
    return torch.hypot(torch.cos(theta).mean(dim=1), torch.sin(theta).mean(dim=1))  # (B,)


# --------------------------------------------------------------------------------------------
# position metrics
# --------------------------------------------------------------------------------------------


def centroid(pos: Tensor) -> Tensor:
    """Flock centroid, the mean robot position; the episode ends when it reaches the goal.

    Args:
        pos: `(B, n, 2)` robot positions [m].

    Returns:
        `(B, 2)` centroid [m].
    """
    _check_pos("pos", pos)
    return pos.mean(dim=1)  # (B, 2)


def cohesion(pos: Tensor) -> Tensor:
    """Cohesion: mean distance of the robots to the flock centroid (docs/environment.md).

    Small values mean a compact flock; a flock that splits or strings out along a corridor
    grows it. 0 for a single robot.

    Args:
        pos: `(B, n, 2)` robot positions [m].

    Returns:
        `(B,)` mean distance [m].
    """
    c = centroid(pos)  # (B, 2)
    return torch.linalg.vector_norm(pos - c[:, None, :], dim=2).mean(dim=1)  # (B,)


def min_pairwise_distance(pos: Tensor) -> Tensor:
    """Minimum inter-robot distance, centre to centre (docs/environment.md).

    The safety margin of the flock: robots of radius `r` touch at `2 r`. `+inf` for a
    single robot, which has no neighbour.

    CPU tensors go through a compiled float64 pair loop, which touches each pair once and
    allocates nothing, where materialising the `(B, n, n)` distance matrix on CPU is far
    slower (docs/performance.md); other devices use the broadcast distance matrix in torch.
    Both give the exact pair distance. It is not differentiable on CPU.

    Args:
        pos: `(B, n, 2)` robot positions [m].

    Returns:
        `(B,)` distance [m].
    """
    _check_pos("pos", pos)
    if pos.device.type != "cpu":
        return _min_pairwise_distance_torch(pos)
    return _from_host(_min_distances(_to_host(pos)), pos)  # (B,)


def _min_pairwise_distance_torch(pos: Tensor) -> Tensor:
    """Device-agnostic [`min_pairwise_distance`][flockzoo.metrics.min_pairwise_distance]:
    `(B, n, 2)` -> `(B,)`."""
    dx = pos[:, :, None, 0] - pos[:, None, :, 0]  # (B, n, n)
    dy = pos[:, :, None, 1] - pos[:, None, :, 1]  # (B, n, n)
    d2 = torch.addcmul(dx * dx, dy, dy)  # (B, n, n)
    d2.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    return torch.sqrt(d2.flatten(1).amin(dim=1))  # (B,)


def _min_distances(pts: np.ndarray) -> np.ndarray:
    """`min_distances`, or while it is not compiled (`flockzoo.coldstart`) its numpy twin:
    the same float64 squared distances, so the same minimum, bit for bit."""
    if ready((min_distances,)):
        return min_distances(pts)
    n = pts.shape[1]
    if n < 2:
        return np.full(pts.shape[0], np.inf)
    i, j = np.triu_indices(n, 1)
    dx = pts[:, j, 0] - pts[:, i, 0]  # (B, pairs)
    dy = pts[:, j, 1] - pts[:, i, 1]  # (B, pairs)
    return np.sqrt((dx * dx + dy * dy).min(axis=1))  # (B,)


SWEEP_MIN_ROBOTS = 64
"""From this many robots `min_distances` sweeps the robots in x order instead of testing
every pair (the sort costs more than the pairs it saves in small worlds)."""


@numba.njit(cache=True, nogil=True)
def min_distances_every_pair(pts: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Closest centre distance per world, testing every pair: the reference of
    `min_distances`. `pts`: float64 `(B, n, 2)` -> `(B,)`."""
    n_worlds, n = pts.shape[0], pts.shape[1]
    out = np.empty(n_worlds)
    for b in range(n_worlds):
        best = np.inf
        for i in range(n - 1):
            xi = pts[b, i, 0]
            yi = pts[b, i, 1]
            for j in range(i + 1, n):
                dx = pts[b, j, 0] - xi
                dy = pts[b, j, 1] - yi
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best = d2
        out[b] = np.sqrt(best)
    return out


@numba.njit(cache=True, nogil=True)
def min_distances(pts: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Closest centre distance per world. `pts`: float64 `(B, n, 2)` -> `(B,)`.

    Why a sweep: testing every pair is n^2 / 2 tests, half a million at n = 1,000. In x
    order, the pairs of robot i end as soon as the x gap alone reaches the best distance so
    far, so a flock costs about n log n. Every pair distance is computed as the pair loop
    computes it (a difference squared does not depend on its sign), so the result equals
    `min_distances_every_pair` exactly, non-finite positions included."""
    n_worlds, n = pts.shape[0], pts.shape[1]
    if n < SWEEP_MIN_ROBOTS:
        return min_distances_every_pair(pts)
    out = np.empty(n_worlds)
    for b in range(n_worlds):
        xs = pts[b, :, 0]
        ys = pts[b, :, 1]
        out[b] = np.sqrt(_swept_min_d2(xs, ys, np.argsort(xs)))
    return out


@numba.njit(cache=True, nogil=True)
def _swept_min_d2(xs: np.ndarray, ys: np.ndarray, order: np.ndarray) -> float:  # pragma: no cover
    """The smallest squared centre distance of one world's n points (xs, ys), swept in the x
    order `order` (`np.argsort(xs)`: NaN last), as `min_distances` explains."""
    n = xs.shape[0]
    best = np.inf
    for a in range(n - 1):
        i = order[a]
        xi = xs[i]
        yi = ys[i]
        for c in range(a + 1, n):
            j = order[c]
            dx = xs[j] - xi
            if dx * dx >= best:
                break
            dy = ys[j] - yi
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
    return best


def step_length(prev_pos: Tensor, pos: Tensor) -> Tensor:
    """Distance each robot moved in one step; summed over an episode it is the
    "distance travelled".

    Args:
        prev_pos: `(B, n, 2)` positions before the step [m].
        pos: `(B, n, 2)` positions after the step [m].

    Returns:
        `(B, n)` step lengths [m].
    """
    _check_pos("prev_pos", prev_pos)
    _check_pos("pos", pos)
    _check_same("prev_pos", prev_pos, "pos", pos)
    return torch.linalg.vector_norm(pos - prev_pos, dim=2)  # (B, n)


# --------------------------------------------------------------------------------------------
# group area: convex hull, Andrew's monotone chain compiled with numba
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def hull_areas(pts: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Convex hull area of each world. `pts`: float64 `(B, n, 2)` -> `(B,)`.

    Andrew's monotone chain: sort by (x, y), build the lower and upper chains keeping only
    left turns, then the shoelace formula over the hull. Collinear or fewer than 3 points
    give a degenerate hull of area 0.
    """
    n_worlds, n = pts.shape[0], pts.shape[1]
    out = np.zeros(n_worlds)
    if n < 3:
        return out
    hull = np.empty((2 * n, 2))
    for b in range(n_worlds):
        xs = pts[b, :, 0]
        ys = pts[b, :, 1]
        out[b] = _chain_area(xs, ys, np.argsort(xs), hull)
    return out


@numba.njit(cache=True, nogil=True)
def _chain_area(
    xs: np.ndarray, ys: np.ndarray, order: np.ndarray, hull: np.ndarray
) -> float:  # pragma: no cover
    """The convex hull area of one world's n >= 3 points (xs, ys), `hull_areas`' monotone
    chain, from `order` = `np.argsort(xs)`, which is put into (x, y) order in place; hull
    (2 n, 2) scratch."""
    n = xs.shape[0]
    # argsort orders by x only; restore (x, y) order inside runs of equal x.
    for i in range(1, n):
        j = i
        while j > 0 and xs[order[j]] == xs[order[j - 1]] and ys[order[j]] < ys[order[j - 1]]:
            order[j], order[j - 1] = order[j - 1], order[j]
            j -= 1
    k = 0
    for step in range(2):  # 0: lower chain left to right, 1: upper chain right to left
        base = k
        for t in range(n):
            i = order[t] if step == 0 else order[n - 1 - t]
            px = xs[i]
            py = ys[i]
            while k >= base + 2:
                ox = hull[k - 2, 0]
                oy = hull[k - 2, 1]
                cross = (hull[k - 1, 0] - ox) * (py - oy) - (hull[k - 1, 1] - oy) * (px - ox)
                if cross > 0.0:
                    break
                k -= 1
            hull[k, 0] = px
            hull[k, 1] = py
            k += 1
        k -= 1  # the chain's last point starts the next chain (or closes the hull)
    area2 = 0.0
    for i in range(k):
        j = i + 1 if i + 1 < k else 0
        area2 += hull[i, 0] * hull[j, 1] - hull[j, 0] * hull[i, 1]
    return 0.5 * abs(area2)


@numba.njit(cache=True, nogil=True)
def hull_areas_and_min_distances(
    pts: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """`hull_areas(pts)` and `min_distances(pts)`, the same numbers bit for bit, with one
    sort of each world's x coordinates for both (the compiled task steps' metrics: the two
    sorts were a tenth of the task step at n = 100). `pts`: float64 `(B, n, 2)`."""
    n_worlds, n = pts.shape[0], pts.shape[1]
    if n < SWEEP_MIN_ROBOTS:  # min_distances sorts nothing there
        return hull_areas(pts), min_distances_every_pair(pts)
    areas = np.empty(n_worlds)
    closest = np.empty(n_worlds)
    hull = np.empty((2 * n, 2))
    for b in range(n_worlds):
        xs = pts[b, :, 0]
        ys = pts[b, :, 1]
        order = np.argsort(xs)
        closest[b] = np.sqrt(_swept_min_d2(xs, ys, order))  # before the (x, y) reorder
        areas[b] = _chain_area(xs, ys, order, hull)
    return areas, closest


def _hull_areas(pts: np.ndarray) -> np.ndarray:
    """`hull_areas`, or while it is not compiled (`flockzoo.coldstart`) the same loops in
    Python: the same float64 operations in the same order, so the same areas, bit for bit
    (slow at large n: a process that steps on numba compiles the kernel, or finds it cached)."""
    if ready((hull_areas,)):
        return hull_areas(pts)
    return np.array([_hull_area(world.tolist()) for world in pts])  # (B,)


def _hull_area(points: list[list[float]]) -> float:
    """One world of `hull_areas` in Python: `points` n [x, y] pairs."""
    n = len(points)
    if n < 3:
        return 0.0
    xs = [p[0] for p in points]
    ys = [p[1] for p in points]
    # (x, y) order; points equal in both are interchangeable for the hull
    order = sorted(range(n), key=lambda i: (xs[i], ys[i]))
    hull: list[tuple[float, float]] = [(0.0, 0.0)] * (2 * n)
    k = 0
    for step in range(2):  # 0: lower chain left to right, 1: upper chain right to left
        base = k
        for t in range(n):
            i = order[t] if step == 0 else order[n - 1 - t]
            px, py = xs[i], ys[i]
            while k >= base + 2:
                ox, oy = hull[k - 2]
                cross = (hull[k - 1][0] - ox) * (py - oy) - (hull[k - 1][1] - oy) * (px - ox)
                if cross > 0.0:
                    break
                k -= 1
            hull[k] = (px, py)
            k += 1
        k -= 1  # the chain's last point starts the next chain (or closes the hull)
    area2 = 0.0
    for i in range(k):
        j = i + 1 if i + 1 < k else 0
        area2 += hull[i][0] * hull[j][1] - hull[j][0] * hull[i][1]
    return 0.5 * abs(area2)


def group_area(pos: Tensor) -> Tensor:
    """Group area: area of the convex hull of the robot positions (docs/environment.md).

    The flock's footprint: how much of the free space it sweeps at once and how much it
    must contract to pass a corridor. Degenerate hulls (fewer than 3 robots, all collinear or
    coincident) have area 0. Robot bodies are not included (centres only).

    The hull is a compiled monotone-chain kernel over float64 numpy, so a CUDA input is
    copied to the host (one `B x n x 2` transfer) and the result copied back. It is not
    differentiable.

    Args:
        pos: `(B, n, 2)` robot positions [m].

    Returns:
        `(B,)` area [m^2].
    """
    _check_pos("pos", pos)
    return _from_host(_hull_areas(_to_host(pos)), pos)  # (B,)


# --------------------------------------------------------------------------------------------
# everything at once, for env infos
# --------------------------------------------------------------------------------------------


class FlockMetrics(TypedDict):
    """Per-world flock metrics of one step, each a `(B,)` tensor (docs/environment.md)."""

    alignment: Tensor
    """Alignment A with the path, in [-1, 1]."""
    polarization: Tensor
    """Polarization P, in [0, 1]."""
    cohesion: Tensor
    """Mean distance to the centroid [m]."""
    group_area: Tensor
    """Convex hull area [m^2]."""
    min_distance: Tensor
    """Minimum centre-to-centre inter-robot distance [m]; +inf for n = 1."""


def flock_metrics(pos: Tensor, theta: Tensor, path_angle: Tensor) -> FlockMetrics:
    """All per-step flock-shape metrics in one call, for env `infos`.

    Args:
        pos: `(B, n, 2)` robot positions [m].
        theta: `(B, n)` robot headings [rad].
        path_angle: `(B, n)` path tangent direction at each robot's nearest path point [rad].

    Returns:
        A [`FlockMetrics`][flockzoo.metrics.FlockMetrics] dict of `(B,)` tensors.
    """
    _check_pos("pos", pos)
    _check_angles("theta", theta)
    if theta.shape != pos.shape[:2]:
        raise ValueError(
            f"theta must have shape (B, n) = {tuple(pos.shape[:2])} to match pos, "
            f"got {tuple(theta.shape)}"
        )
    pts = _to_host(pos)  # one host copy shared by both compiled kernels
    if pos.device.type == "cpu":
        min_distance = _from_host(_min_distances(pts), pos)
    else:
        min_distance = _min_pairwise_distance_torch(pos)
    return FlockMetrics(
        alignment=alignment(theta, path_angle),
        polarization=polarization(theta),
        cohesion=cohesion(pos),
        group_area=_from_host(_hull_areas(pts), pos),
        min_distance=min_distance,
    )
