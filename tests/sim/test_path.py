"""Nearest-point queries on the navigation path: compiled and torch versions agree."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flockzoo.sim.path import PathGeometry, point_at_arc

L_PATH = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])


def make(vertices=L_PATH, dtype=torch.float64):
    return PathGeometry(vertices, torch.device("cpu"), dtype)


def test_known_points_on_an_l_shaped_path():
    path = make()
    points = torch.tensor([[[1.0, 0.5], [4.5, 2.0], [-1.0, -1.0], [9.0, 9.0]]], dtype=torch.float64)
    for backend in ("numba", "torch"):
        angle, arc = path.project(points, backend=backend)
        torch.testing.assert_close(
            angle[0], torch.tensor([0.0, math.pi / 2, 0.0, math.pi / 2], dtype=torch.float64)
        )
        torch.testing.assert_close(arc[0], torch.tensor([1.0, 6.0, 0.0, 7.0], dtype=torch.float64))
    assert path.length == pytest.approx(7.0)
    torch.testing.assert_close(path.goal, torch.tensor([4.0, 3.0], dtype=torch.float64))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), vertices=st.integers(2, 8))
def test_numba_matches_torch(seed, vertices):
    rng = np.random.default_rng(seed)
    path = make(rng.uniform(-5, 5, (vertices, 2)))
    points = torch.as_tensor(rng.uniform(-6, 6, (3, 17, 2)))
    a_angle, a_arc = path.project(points, backend="numba")
    b_angle, b_arc = path.project(points, backend="torch")
    assert a_angle.shape == a_arc.shape == (3, 17)
    torch.testing.assert_close(a_arc, b_arc)
    torch.testing.assert_close(a_angle, b_angle)


def test_degenerate_path_raises():
    with pytest.raises(ValueError, match="non-zero length"):
        make(np.array([[1.0, 1.0], [1.0, 1.0]]))


def test_point_at_arc_on_an_l_shaped_path_clamps_to_the_ends():
    path = make()
    arcs = torch.tensor([[-1.0, 0.0, 2.5, 4.0, 5.5, 7.0, 30.0]], dtype=torch.float64)
    expected = [[0, 0], [0, 0], [2.5, 0], [4, 0], [4, 1.5], [4, 3], [4, 3]]
    torch.testing.assert_close(path.point_at(arcs)[0], torch.tensor(expected, dtype=torch.float64))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), vertices=st.integers(2, 8))
def test_compiled_point_at_arc_matches_torch(seed, vertices):
    rng = np.random.default_rng(seed)
    path = make(rng.uniform(-5, 5, (vertices, 2)))
    arcs = rng.uniform(-2.0, path.length + 2.0, 25)
    arcs[:3] = [0.0, path.length, float(path.start_length[-1])]  # the ends and a vertex
    expected = path.point_at(torch.as_tensor(arcs))
    got = [
        point_at_arc(a, path.segments.numpy(), path.seg_length.numpy(), path.start_length.numpy())
        for a in arcs
    ]
    torch.testing.assert_close(torch.tensor(got, dtype=torch.float64), expected)
