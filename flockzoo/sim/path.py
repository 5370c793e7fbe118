"""The navigation path as arrays, for nearest-point queries in the hot loop.

Every step needs, for each robot (and the flock centroid), the nearest point of the path: its
tangent direction is the alignment reference of the reward and the observation, its arc length
is the progress metric. Two implementations with one contract: vectorized torch (any device)
and a compiled loop (CPU, where torch's per-op overhead would dominate small flocks). The tests
compare them.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch

from flockzoo.sim._copies import pack, unpack
from flockzoo.sim.dynamics import segment_offsets


@nb.njit(cache=True, nogil=True)
def project_points(
    points: np.ndarray,
    segments: np.ndarray,
    tangent: np.ndarray,
    seg_length: np.ndarray,
    start_length: np.ndarray,
    out_angle: np.ndarray,
    out_arc: np.ndarray,
) -> None:
    """Compiled nearest-path-point query, the loop behind `PathGeometry.project` on the CPU
    (the task kernel calls it too): points (m, 2); segments (P, 4); tangent, seg_length,
    start_length (P,) as in `PathGeometry`; out_angle, out_arc (m,), written in place."""
    for i in range(points.shape[0]):
        px = points[i, 0]
        py = points[i, 1]
        best = math.inf
        best_k = 0
        best_t = 0.0
        for k in range(segments.shape[0]):
            x0 = segments[k, 0]
            y0 = segments[k, 1]
            ex = segments[k, 2] - x0
            ey = segments[k, 3] - y0
            t = ((px - x0) * ex + (py - y0) * ey) / (seg_length[k] * seg_length[k])
            t = min(1.0, max(0.0, t))
            # same expression as segment_offsets, so ties (a point nearest to a shared
            # vertex) round identically in both implementations
            dx = (px - x0) - t * ex
            dy = (py - y0) - t * ey
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
                best_k = k
                best_t = t
        out_angle[i] = tangent[best_k]
        out_arc[i] = start_length[best_k] + best_t * seg_length[best_k]


@nb.njit(cache=True, nogil=True)
def point_at_arc(
    arc: float, segments: np.ndarray, seg_length: np.ndarray, start_length: np.ndarray
) -> tuple[float, float]:
    """Compiled twin of `PathGeometry.point_at` for one arc length [m] (the task kernel's
    lookahead point): the point of the path at that arc, clamped to the path's ends."""
    last = segments.shape[0] - 1
    arc = min(max(arc, 0.0), start_length[last] + seg_length[last])
    k = 0
    for j in range(1, last + 1):  # the last segment starting at or before `arc`
        if start_length[j] <= arc:
            k = j
    t = min(1.0, max(0.0, (arc - start_length[k]) / seg_length[k]))
    x = segments[k, 0] + t * (segments[k, 2] - segments[k, 0])
    y = segments[k, 1] + t * (segments[k, 3] - segments[k, 1])
    return x, y


class PathGeometry:
    """A polyline path: `segments` (P, 4), `tangent` (P,) direction of each segment [rad],
    `seg_length` / `start_length` (P,) [m], total `length` [m] and `goal` (2,).

    A point whose nearest path point is a vertex shared by two segments takes the tangent of
    the earlier segment.
    """

    def __init__(self, vertices: np.ndarray, device: torch.device, dtype: torch.dtype) -> None:
        vertices = np.array(vertices, dtype=np.float64)
        delta = np.diff(vertices, axis=0)
        keep = np.hypot(delta[:, 0], delta[:, 1]) > 0
        starts, ends = vertices[:-1][keep], vertices[1:][keep]
        if len(starts) == 0:
            raise ValueError("the navigation path has no segment of non-zero length")
        seg_len = np.hypot(*(ends - starts).T)
        self.device = torch.device(device)

        def tensor(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=self.device)

        self.segments = tensor(np.hstack([starts, ends]))
        self.tangent = tensor(np.arctan2(*(ends - starts).T[::-1]))
        self.seg_length = tensor(seg_len)
        self.start_length = tensor(np.concatenate([[0.0], np.cumsum(seg_len)[:-1]]))
        self.length = float(seg_len.sum())
        self.goal = tensor(vertices[-1])

    # copies and pickles: tensors by value (sim/_copies.py)
    def __getstate__(self) -> dict:
        return pack(self.__dict__)

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(unpack(state))

    def project(
        self, points: torch.Tensor, backend: str = "auto"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Nearest path point of each point: (tangent angle, arc length), each points.shape[:-1].

        backend: "auto" (compiled on CPU, torch elsewhere), "numba" or "torch".
        """
        if backend == "auto":
            backend = "numba" if points.device.type == "cpu" else "torch"
        if backend == "torch":
            return self._project_torch(points)
        flat = points.detach().reshape(-1, 2).contiguous()
        angle = torch.empty(flat.shape[0], dtype=points.dtype)
        arc = torch.empty(flat.shape[0], dtype=points.dtype)
        project_points(
            flat.numpy(),
            self.segments.numpy(),
            self.tangent.numpy(),
            self.seg_length.numpy(),
            self.start_length.numpy(),
            angle.numpy(),
            arc.numpy(),
        )
        shape = points.shape[:-1]
        return angle.reshape(shape), arc.reshape(shape)

    def point_at(self, arc: torch.Tensor) -> torch.Tensor:
        """(..., 2) points of the path at arc lengths `arc` (...) [m], clamped to its ends.

        An arc on a vertex shared by two segments gives the vertex either way; the compiled
        twin is `point_at_arc`.
        """
        last = self.segments.shape[0] - 1
        arc = arc.clamp(0.0, self.length)  # (t is clamped below too: no rounding past the end)
        flat = arc.reshape(-1).contiguous()
        k = (torch.searchsorted(self.start_length, flat, right=True) - 1).clamp(0, last)
        k = k.reshape(arc.shape)
        t = ((arc - self.start_length[k]) / self.seg_length[k]).clamp(0.0, 1.0)
        seg = self.segments[k]  # (..., 4)
        return seg[..., :2] + t.unsqueeze(-1) * (seg[..., 2:] - seg[..., :2])

    def _project_torch(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        off = segment_offsets(points, self.segments)  # (..., P, 2)
        dist2 = (off * off).sum(-1)
        # ties (a point nearest to a shared vertex) go to the lowest segment index, as in
        # the compiled loop; argmin alone does not promise which tied index it returns
        index = torch.arange(dist2.shape[-1], device=points.device)
        tied = dist2 <= dist2.min(-1, keepdim=True).values
        nearest = torch.where(tied, index, dist2.shape[-1]).min(-1).values  # (...)
        seg = self.segments[nearest]  # (..., 4)
        ab = seg[..., 2:] - seg[..., :2]
        t = ((points - seg[..., :2]) * ab).sum(-1) / (self.seg_length[nearest] ** 2)
        arc = self.start_length[nearest] + t.clamp(0.0, 1.0) * self.seg_length[nearest]
        return self.tangent[nearest], arc
