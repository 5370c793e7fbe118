"""Query kernels of the navigation field (`flockzoo.geometry.field`) for the hot loop.

The task needs D and φ at every robot at every step. Three samplers with one contract, the one
of `flockzoo.geometry.field.sample_arrays` (bilinear between cell centres, points clamped to
the raster, the direction renormalized and, where the interpolated vector vanishes, the
direction of the corner with the largest weight):

* `sample_numpy`: the plain numpy reference (that function itself);
* `sample_point`: a compiled scalar function that other numba kernels call per robot, and
  `sample_batch`, its loop over (B, n, 2) points;
* `sample_torch`: plain torch, any device and float dtype, for the torch backend.

They all take the arrays of `NavigationField.arrays()`: distance, dir_x, dir_y (H, W) and
params = [origin_x, origin_y, cell, 0]. tests/sim/test_field_query.py checks that they agree.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch

from flockzoo.geometry.field import ZERO_NORM, sample_arrays

sample_numpy = sample_arrays
"""(distance, dir_x, dir_y, params, points (..., 2)) -> (D, ux, uy), each (...): the reference."""


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def sample_point(distance, dir_x, dir_y, params, x, y):
    """(D, ux, uy) of the field at one point (x, y), float64; callable from other kernels."""
    h = distance.shape[0]
    w = distance.shape[1]
    cell = params[2]
    fx = min(max((x - params[0]) / cell, 0.0), w - 1.0)
    fy = min(max((y - params[1]) / cell, 0.0), h - 1.0)
    i0 = min(int(fx), w - 2)  # fx >= 0: truncation is floor
    j0 = min(int(fy), h - 2)
    tx = fx - i0
    ty = fy - j0
    w00 = (1.0 - ty) * (1.0 - tx)
    w01 = (1.0 - ty) * tx
    w10 = ty * (1.0 - tx)
    w11 = ty * tx
    i1 = i0 + 1
    j1 = j0 + 1
    d = w00 * distance[j0, i0] + w01 * distance[j0, i1] + w10 * distance[j1, i0]
    d += w11 * distance[j1, i1]
    ux = w00 * dir_x[j0, i0] + w01 * dir_x[j0, i1] + w10 * dir_x[j1, i0] + w11 * dir_x[j1, i1]
    uy = w00 * dir_y[j0, i0] + w01 * dir_y[j0, i1] + w10 * dir_y[j1, i0] + w11 * dir_y[j1, i1]
    norm = math.sqrt(ux * ux + uy * uy)
    if norm >= ZERO_NORM:
        return d, ux / norm, uy / norm
    # the corner with the largest weight, the first on a tie (as np.argmax)
    jb, ib, best = j0, i0, w00
    if w01 > best:
        jb, ib, best = j0, i1, w01
    if w10 > best:
        jb, ib, best = j1, i0, w10
    if w11 > best:
        jb, ib = j1, i1
    return d, dir_x[jb, ib], dir_y[jb, ib]


@nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def sample_batch(distance, dir_x, dir_y, params, points, out_d, out_ux, out_uy):
    """`sample_point` over points (B, n, 2), written into out_d, out_ux, out_uy (B, n)."""
    for b in range(points.shape[0]):
        for i in range(points.shape[1]):
            d, ux, uy = sample_point(
                distance,
                dir_x,
                dir_y,
                params,
                np.float64(points[b, i, 0]),
                np.float64(points[b, i, 1]),
            )
            out_d[b, i] = d
            out_ux[b, i] = ux
            out_uy[b, i] = uy


def sample_numba(
    distance: np.ndarray,
    dir_x: np.ndarray,
    dir_y: np.ndarray,
    params: np.ndarray,
    points: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(D, ux, uy), each (B, n) float64, at points (B, n, 2) through `sample_batch`."""
    assert points.ndim == 3 and points.shape[-1] == 2, points.shape
    shape = points.shape[:2]
    out = (np.empty(shape), np.empty(shape), np.empty(shape))
    sample_batch(distance, dir_x, dir_y, params, points, *out)
    return out


def sample_torch(
    distance_t: torch.Tensor,
    dir_x_t: torch.Tensor,
    dir_y_t: torch.Tensor,
    params: np.ndarray | torch.Tensor | tuple[float, ...],
    points: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(D, angle [rad]), each (B, n) in points' dtype and device, at points (B, n, 2).

    distance_t, dir_x_t, dir_y_t: (H, W) tensors on points' device (any float dtype; the result
    is computed in points' dtype); params as in `NavigationField.arrays` (read as Python
    floats). Same contract as `sample_numpy`; the angle is atan2(uy, ux).
    """
    assert points.ndim == 3 and points.shape[-1] == 2, points.shape
    ox, oy, cell = (float(v) for v in params[:3])
    h, w = distance_t.shape
    dtype = points.dtype
    fx = ((points[..., 0] - ox) / cell).clamp(0.0, w - 1.0)  # (B, n)
    fy = ((points[..., 1] - oy) / cell).clamp(0.0, h - 1.0)
    i0 = fx.floor().long().clamp(max=w - 2)
    j0 = fy.floor().long().clamp(max=h - 2)
    tx = fx - i0.to(dtype)
    ty = fy - j0.to(dtype)
    weights = torch.stack(
        [(1 - ty) * (1 - tx), (1 - ty) * tx, ty * (1 - tx), ty * tx], dim=-1
    )  # (B, n, 4)
    flat = torch.stack([j0 * w + i0, j0 * w + i0 + 1, (j0 + 1) * w + i0, (j0 + 1) * w + i0 + 1], -1)

    def corners(a: torch.Tensor) -> torch.Tensor:  # (B, n, 4)
        return a.reshape(-1).to(dtype)[flat]

    cx = corners(dir_x_t)
    cy = corners(dir_y_t)
    d = (weights * corners(distance_t)).sum(-1)
    ux = (weights * cx).sum(-1)
    uy = (weights * cy).sum(-1)
    small = torch.hypot(ux, uy) < ZERO_NORM
    best = weights.argmax(dim=-1, keepdim=True)  # the first maximum on a tie
    ux = torch.where(small, cx.gather(-1, best).squeeze(-1), ux)
    uy = torch.where(small, cy.gather(-1, best).squeeze(-1), uy)
    return d, torch.atan2(uy, ux)
