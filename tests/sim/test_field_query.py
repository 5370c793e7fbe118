"""The three navigation-field samplers (numpy reference, numba, torch) agree."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import flockzoo.scenarios
from flockzoo.geometry.field import build_field
from flockzoo.sim.field import sample_batch, sample_numba, sample_numpy, sample_point, sample_torch


@pytest.fixture(scope="module")
def arrays():
    return build_field(flockzoo.scenarios.make("corridor", n_agents=9, seed=0), 0.105).arrays()


def torch_arrays(arrays, dtype=torch.float64):
    return [torch.tensor(a, dtype=dtype) for a in arrays[:3]]  # a copy: the arrays are read-only


def random_points(arrays, shape, seed):
    """Points over the raster and a margin of 1 m beyond it (clamped there), (*shape, 2)."""
    distance, _, _, params = arrays
    h, w = distance.shape
    lo = params[:2] - 1.0
    hi = params[:2] + params[2] * np.array([w - 1, h - 1]) + 1.0
    return np.random.default_rng(seed).uniform(lo, hi, (*shape, 2))


def test_numba_and_torch_agree_with_the_numpy_reference(arrays):
    pts = random_points(arrays, (4, 300), seed=0)
    d, ux, uy = sample_numpy(*arrays, pts)
    assert np.allclose(np.hypot(ux, uy), 1.0)
    nd, nux, nuy = sample_numba(*arrays, pts)
    np.testing.assert_allclose(nd, d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nux, ux, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nuy, uy, rtol=0, atol=1e-12)
    td, ta = sample_torch(*torch_arrays(arrays), arrays[3], torch.as_tensor(pts))
    np.testing.assert_allclose(td.numpy(), d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ta.numpy(), np.arctan2(uy, ux), rtol=0, atol=1e-12)
    # float32 points and tables: the same up to float32 rounding
    td32, ta32 = sample_torch(
        *torch_arrays(arrays, torch.float32), arrays[3], torch.as_tensor(pts, dtype=torch.float32)
    )
    assert td32.dtype == torch.float32
    assert np.abs(td32.numpy() - d).max() < 1e-4
    dang = np.angle(np.exp(1j * (ta32.numpy() - np.arctan2(uy, ux))))
    assert np.abs(dang).max() < 1e-3


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-20, 40), y=st.floats(-20, 40))
def test_the_scalar_kernel_is_the_reference_at_any_point(arrays, x, y):
    d, ux, uy = sample_numpy(*arrays, np.array([x, y]))
    sd, sux, suy = sample_point(*arrays, x, y)
    assert abs(sd - d) <= 1e-12 and abs(sux - ux) <= 1e-12 and abs(suy - uy) <= 1e-12


def test_a_vanishing_interpolated_direction_takes_the_nearest_corner_in_all_three():
    distance = np.zeros((2, 2))
    dir_x = np.array([[1.0, -1.0], [1.0, -1.0]])  # two routes meeting on a ridge at x = 0.5
    dir_y = np.zeros((2, 2))
    params = np.array([0.0, 0.0, 1.0, 0.0])
    pts = np.array([[[0.5, 0.25], [0.5, 0.75], [0.49, 0.5]]])
    _, ux, uy = sample_numpy(distance, dir_x, dir_y, params, pts)
    # ties go to the first corner of (j0, i0), (j0, i0 + 1), (j0 + 1, i0), (j0 + 1, i0 + 1)
    assert ux.tolist() == [[1.0, 1.0, 1.0]] and uy.tolist() == [[0.0, 0.0, 0.0]]
    _, nux, nuy = sample_numba(distance, dir_x, dir_y, params, pts)
    assert nux.tolist() == ux.tolist() and nuy.tolist() == uy.tolist()
    _, ta = sample_torch(
        *map(torch.as_tensor, (distance, dir_x, dir_y)), params, torch.as_tensor(pts)
    )
    assert ta.tolist() == [[0.0, 0.0, 0.0]]


def test_sample_point_is_callable_from_another_kernel(arrays):
    @nb.njit
    def mean_distance(distance, dir_x, dir_y, params, points):
        total = 0.0
        for k in range(points.shape[0]):
            d, _, _ = sample_point(distance, dir_x, dir_y, params, points[k, 0], points[k, 1])
            total += d
        return total / points.shape[0]

    pts = random_points(arrays, (50,), seed=1)
    assert mean_distance(*arrays, pts) == pytest.approx(sample_numpy(*arrays, pts)[0].mean())
    out = [np.empty((1, 50)) for _ in range(3)]
    sample_batch(*arrays, pts[None].astype(np.float32), *out)  # float32 points are read as float64
    np.testing.assert_allclose(
        out[0][0], sample_numpy(*arrays, pts.astype(np.float32))[0], atol=1e-12
    )
