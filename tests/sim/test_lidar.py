"""LiDAR ray casting: analytic cases, agreement of every backend with the reference, errors.

Every backend is checked against ``lidar_reference`` (plain loops, the judge). The numba
backend is run through both its serial and its parallel kernel, since which one runs in
production depends on the problem size.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flockzoo.config import FlockConfig
from flockzoo.sim import _lidar_kernels
from flockzoo.sim.lidar import (
    LIDAR_BACKENDS,
    LidarSpec,
    cast_lidar,
    lidar_numba,
    lidar_reference,
    lidar_torch,
)
from tests.sim.lidar_exact import lidar_unculled

R = 0.105
RMIN, RMAX = 0.12, 3.5
ATOL = 1e-6


def all_backends(pos, theta, seg, radius=R, n_beams=36, rmin=RMIN, rmax=RMAX):
    """{name: (B, n, K) float64 numpy} of every implementation on the same inputs."""
    pos = np.asarray(pos, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    seg = np.asarray(seg, dtype=np.float64).reshape(-1, 4)
    args = (radius, n_beams, rmin, rmax)
    tp, tt, ts = torch.from_numpy(pos), torch.from_numpy(theta), torch.from_numpy(seg)
    return {
        "reference": lidar_reference(pos, theta, seg, *args),
        "numba_serial": lidar_numba(pos, theta, seg, *args, parallel=False),
        "numba_parallel": lidar_numba(pos, theta, seg, *args, parallel=True),
        "torch": lidar_torch(tp, tt, ts, *args).numpy(),
        "cast_auto": cast_lidar(tp, tt, ts, *args).numpy(),
    }


def assert_all_equal(results, expected=None, atol=ATOL):
    """Every backend agrees with the reference (and with ``expected`` where given)."""
    ref = results["reference"]
    if expected is not None:
        np.testing.assert_allclose(ref, expected, atol=atol, err_msg="reference")
    for name, value in results.items():
        assert value.shape == ref.shape, name
        np.testing.assert_allclose(value, ref, atol=atol, rtol=0, err_msg=name)


def box(x0, y0, x1, y1):
    """The 4 wall segments (4, 4) of an axis-aligned box."""
    return np.array(
        [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]], dtype=np.float64
    )


# ---------------------------------------------------------------------------------------------
# analytic cases
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("d", [0.5, 1.7, 3.2])
def test_wall_straight_ahead_reads_its_distance(d):
    wall = np.array([[d, -10.0, d, 10.0]])
    res = all_backends([[[0.0, 0.0]]], [[0.0]], wall, n_beams=36)
    assert_all_equal(res)
    scan = res["reference"][0, 0]
    assert scan[0] == pytest.approx(d, abs=ATOL)
    # Beam k at angle a hits x = d at d / cos(a), while that is within range.
    for k in range(36):
        a = 2 * math.pi * k / 36
        expected = d / math.cos(a) if math.cos(a) > 1e-9 else math.inf
        assert scan[k] == pytest.approx(min(expected, RMAX), abs=ATOL), k


@pytest.mark.parametrize("dist", [0.3, 1.0, 3.0])
def test_robot_straight_ahead_reads_centre_distance_minus_radius(dist):
    pos = [[[0.0, 0.0], [dist, 0.0]]]
    theta = [[0.0, math.pi]]  # facing each other
    res = all_backends(pos, theta, np.zeros((0, 4)))
    assert_all_equal(res)
    assert res["reference"][0, 0, 0] == pytest.approx(dist - R, abs=ATOL)
    assert res["reference"][0, 1, 0] == pytest.approx(dist - R, abs=ATOL)
    # Beam 18 of robot 0 points away from robot 1 into empty space.
    assert res["reference"][0, 0, 18] == RMAX


def test_empty_world_reads_range_max():
    res = all_backends([[[0.0, 0.0]], [[5.0, 5.0]]], [[0.3], [-2.0]], np.zeros((0, 4)))
    assert_all_equal(res, expected=np.full((2, 1, 36), RMAX))


def test_robot_beyond_range_is_not_seen():
    pos = [[[0.0, 0.0], [RMAX + R + 0.01, 0.0]]]
    res = all_backends(pos, [[0.0, 0.0]], np.zeros((0, 4)))
    assert_all_equal(res, expected=np.full((1, 2, 36), RMAX))


def test_hit_closer_than_range_min_reads_range_min():
    wall = np.array([[0.05, -1.0, 0.05, 1.0]])
    res = all_backends([[[0.0, 0.0]]], [[0.0]], wall)
    assert_all_equal(res)
    assert res["reference"][0, 0, 0] == RMIN


@pytest.mark.parametrize("n_beams", [4, 8, 36, 360])
def test_beam_convention_counter_clockwise_from_heading(n_beams):
    """Beam 0 along the heading, beam n/4 at +90 degrees (CCW), beam 3n/4 at -90 degrees."""
    d = 1.25
    wall_left = np.array([[-10.0, d, 10.0, d]])  # y = +d
    q = n_beams // 4
    res = all_backends([[[0.0, 0.0]]], [[0.0]], wall_left, n_beams=n_beams)
    assert_all_equal(res)
    scan = res["reference"][0, 0]
    assert scan[q] == pytest.approx(d, abs=ATOL)
    assert scan[3 * q] == RMAX
    assert scan[0] == RMAX
    # The same robot turned by +90 degrees now sees that wall on beam 0.
    res = all_backends([[[0.0, 0.0]]], [[math.pi / 2]], wall_left, n_beams=n_beams)
    assert_all_equal(res)
    scan = res["reference"][0, 0]
    assert scan[0] == pytest.approx(d, abs=ATOL)
    assert scan[q] == RMAX  # now pointing along -x
    assert scan[2 * q] == RMAX  # now pointing along -y, away from the wall


def test_heading_far_outside_minus_pi_pi():
    wall = np.array([[1.0, -10.0, 1.0, 10.0]])
    base = all_backends([[[0.0, 0.0]]], [[0.4]], wall)["reference"]
    for theta in (0.4 + 2 * math.pi * 1000, 0.4 - 2 * math.pi * 37):
        res = all_backends([[[0.0, 0.0]]], [[theta]], wall)
        assert_all_equal(res, expected=base, atol=1e-9)


def test_box_walls_from_the_centre():
    res = all_backends([[[1.0, 1.0]]], [[0.0]], box(0.0, 0.0, 2.0, 2.0), n_beams=8)
    assert_all_equal(res)
    diag = math.sqrt(2.0)  # beams at 45 degrees reach the corners exactly
    np.testing.assert_allclose(res["reference"][0, 0], [1, diag] * 4, atol=ATOL)


def test_segment_on_the_beam_line_is_hit_at_its_near_end():
    collinear = np.array([[2.0, 0.0, 3.0, 0.0], [-3.0, 0.0, -2.5, 0.0]])
    res = all_backends([[[0.0, 0.0]]], [[0.0]], collinear, n_beams=4)
    assert_all_equal(res, expected=[[[2.0, RMAX, 2.5, RMAX]]])


def test_zero_length_segment_is_a_point_obstacle():
    point = np.array([[1.5, 0.0, 1.5, 0.0]])
    res = all_backends([[[0.0, 0.0]]], [[0.0]], point, n_beams=4)
    assert_all_equal(res, expected=[[[1.5, RMAX, RMAX, RMAX]]])


def test_origin_inside_another_disc_reads_range_min_everywhere():
    pos = [[[0.0, 0.0], [0.05, 0.0], [2.0, 0.0]]]
    res = all_backends(pos, [[0.0, 0.0, 0.0]], box(-3, -3, 3, 3))
    assert_all_equal(res)
    assert (res["reference"][0, :2] == RMIN).all()


def test_single_beam_and_single_robot():
    res = all_backends([[[0.0, 0.0]]], [[math.pi]], np.array([[-0.8, -1, -0.8, 1]]), n_beams=1)
    assert_all_equal(res, expected=[[[0.8]]])


def test_worlds_do_not_see_each_other():
    """Robot 1 of world 0 sits in front of robot 0; world 1 is the same minus that robot."""
    pos = np.array([[[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, -3.0]]])
    res = all_backends(pos, np.zeros((2, 2)), np.zeros((0, 4)))
    assert_all_equal(res)
    assert res["reference"][0, 0, 0] == pytest.approx(1.0 - R)
    assert res["reference"][1, 0, 0] == RMAX


def test_zero_worlds_and_zero_robots():
    for shape in ((0, 3), (2, 0)):
        pos = np.zeros((*shape, 2))
        res = all_backends(pos, np.zeros(shape), box(0, 0, 1, 1))
        for value in res.values():
            assert value.shape == (*shape, 36)


# ---------------------------------------------------------------------------------------------
# agreement on random worlds
# ---------------------------------------------------------------------------------------------


def random_world(rng, n_worlds, n, radius, side, n_extra):
    """Non-overlapping robots inside a side x side box; segments = box walls + random ones."""
    pos = np.empty((n_worlds, n, 2))
    for b in range(n_worlds):
        placed = []
        while len(placed) < n:
            p = rng.uniform(radius, side - radius, size=2)
            if all(np.hypot(*(p - q)) > 2 * radius + 1e-3 for q in placed):
                placed.append(p)
        pos[b] = placed
    theta = rng.uniform(-4 * math.pi, 4 * math.pi, size=(n_worlds, n))
    extra = rng.uniform(-0.5, side + 0.5, size=(n_extra, 4))
    return pos, theta, np.concatenate([box(0, 0, side, side), extra])


@st.composite
def worlds(draw):
    n_beams = draw(st.sampled_from([1, 7, 36, 360]))
    # Keep the reference's B * n * K * (n + S) loop under ~40k ray tests.
    n_max = 8 if n_beams <= 36 else 3
    n = draw(st.integers(1, n_max))
    n_worlds = draw(st.integers(1, 3 if n_beams <= 36 else 1))
    radius = draw(st.floats(0.02, 0.3))
    side = draw(st.floats(1.0, 8.0)) + math.sqrt(n) * 4 * radius
    n_extra = draw(st.integers(0, 3))
    range_min = draw(st.floats(0.0, 0.3))
    range_max = draw(st.floats(range_min, 6.0))
    seed = draw(st.integers(0, 2**32 - 1))
    pos, theta, seg = random_world(np.random.default_rng(seed), n_worlds, n, radius, side, n_extra)
    return pos, theta, seg, radius, n_beams, range_min, range_max


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(worlds())
def test_backends_agree_on_random_worlds(world):
    pos, theta, seg, radius, n_beams, range_min, range_max = world
    res = all_backends(pos, theta, seg, radius, n_beams, range_min, range_max)
    assert_all_equal(res)
    for name, value in res.items():
        assert value.shape == (*pos.shape[:2], n_beams), name
        assert np.isfinite(value).all(), name
        assert (value >= range_min).all() and (value <= range_max).all(), name


@pytest.mark.parametrize("n_beams", [1, 7, 36, 360])
def test_backends_agree_on_a_batch(n_beams):
    rng = np.random.default_rng(n_beams)
    pos, theta, seg = random_world(rng, 3, 6 if n_beams < 360 else 3, R, 3.0, 3)
    assert_all_equal(all_backends(pos, theta, seg, n_beams=n_beams))


def test_backends_agree_on_a_dense_flock():
    """A jittered 0.5 m grid as in the benchmark: many narrow, partly occluded discs."""
    rng = np.random.default_rng(7)
    grid = np.stack(np.meshgrid(np.arange(5), np.arange(5), indexing="ij"), -1).reshape(-1, 2)
    pos = 1.0 + 0.5 * grid + rng.uniform(-0.1, 0.1, size=(2, 25, 2))
    theta = rng.uniform(-math.pi, math.pi, size=(2, 25))
    seg = np.concatenate([box(0, 0, 5, 5), rng.uniform(0, 5, size=(6, 4))])
    res = all_backends(pos, theta, seg, n_beams=36)
    assert_all_equal(res)
    assert (res["reference"] < RMAX).mean() > 0.5  # most beams hit something


def _narrow_boundary_distance(radius, n_beams):
    """Centre distance [m] at which a disc switches between the kernel's one-beam (narrow)
    and its interval (wide) test."""
    scale = n_beams / (2 * math.pi)
    margin = _lidar_kernels.ATAN_TOL * scale + _lidar_kernels.BEAM_EPS
    return math.sqrt((radius * scale / (0.5 - margin)) ** 2 + radius**2)


@pytest.mark.parametrize("n_beams", [1, 7, 36, 360])
def test_discs_at_the_narrow_wide_boundary_and_at_range(n_beams):
    """Neighbours on a ring at the distance where the kernel switches from its one-beam test
    to its interval test (just inside, on, just outside), at every angle between two beams,
    and neighbours exactly at and just inside range_max + r."""
    d_sw = _narrow_boundary_distance(R, n_beams)
    rings = [d_sw * (1 - 1e-9), d_sw, d_sw * (1 + 1e-9), RMAX + R, (RMAX + R) * (1 - 1e-12)]
    spacing = 2 * math.pi / n_beams
    for d in rings:
        if d > RMAX + R:
            continue
        angles = [k * spacing + f * spacing for k in range(min(n_beams, 4)) for f in (0, 0.25, 0.5)]
        pos = [[0.0, 0.0]] + [[d * math.cos(a), d * math.sin(a)] for a in angles]
        pos = np.array(pos)[None]
        res = all_backends(pos, np.zeros((1, len(pos[0]))), np.zeros((0, 4)), n_beams=n_beams)
        assert_all_equal(res)


def test_touching_and_stacked_discs_and_robots_against_walls():
    """Discs touching (centre distance 2r and a hair more), a crowd packed around one robot
    (every neighbour wide, most beams hit several discs), robots touching the walls."""
    side = 2.0
    ring = [
        [1.0 + 2 * R * math.cos(a), 1.0 + 2 * R * math.sin(a)] for a in np.arange(6) * math.pi / 3
    ]
    ring2 = [
        [1.0 + (4 * R + 1e-9) * math.cos(a), 1.0 + (4 * R + 1e-9) * math.sin(a)]
        for a in np.arange(12) * math.pi / 6
    ]
    walls = [[R, 1.0], [side - R, 0.5], [1.5, side - R], [R + 1e-12, R + 1e-12]]
    pos = np.array([[[1.0, 1.0], *ring, *ring2, *walls]])
    theta = np.linspace(-3, 3, pos.shape[1])[None]
    res = all_backends(pos, theta, box(0, 0, side, side))
    assert_all_equal(res)
    assert (res["reference"][0, 0] < 2 * R).all()  # the packed robot sees its ring everywhere


@pytest.mark.parametrize("n", [1, 2])
def test_one_and_two_robots_in_a_box(n):
    rng = np.random.default_rng(n)
    pos, theta, seg = random_world(rng, 3, n, R, 2.5, 2)
    assert_all_equal(all_backends(pos, theta, seg, n_beams=36))


def test_backends_agree_on_a_dense_flock_of_200():
    """n = 200 on a jittered 0.3 m grid: nearly every neighbour in range, many wide discs."""
    rng = np.random.default_rng(200)
    grid = np.stack(np.meshgrid(np.arange(20), np.arange(10), indexing="ij"), -1).reshape(-1, 2)
    pos = 0.5 + 0.3 * grid + rng.uniform(-0.04, 0.04, size=(1, 200, 2))
    theta = rng.uniform(-math.pi, math.pi, size=(1, 200))
    seg = box(0, 0, 6.5, 3.5)
    args = (R, 36, RMIN, RMAX)
    ref = lidar_reference(pos, theta, seg, *args)
    for parallel in (False, True):
        np.testing.assert_allclose(
            lidar_numba(pos, theta, seg, *args, parallel=parallel), ref, atol=ATOL, rtol=0
        )
    p32, t32, s32 = (x.astype(np.float32) for x in (pos, theta, seg))
    np.testing.assert_allclose(lidar_numba(p32, t32, s32, *args), ref, atol=1e-4)


def _grid_worlds():
    """Worlds where cell culling could go wrong: dense, sparse, a line (zero-area bounding
    box), a crowd in one cell, far from the origin, robots on cell borders."""
    rng = np.random.default_rng(13)
    grid = np.stack(np.meshgrid(np.arange(8), np.arange(6), indexing="ij"), -1).reshape(-1, 2)
    dense = 1.0 + 0.3 * grid + rng.uniform(-0.04, 0.04, size=(2, 48, 2))
    yield "dense", dense, box(0, 0, 4, 3.5)
    sparse = rng.uniform(0.2, 11.8, size=(1, 40, 2))
    yield "sparse", sparse, box(0, 0, 12, 12)
    line = np.stack([np.linspace(0.5, 9.5, 30), np.full(30, 1.0)], -1)[None]
    yield "line", line, box(0, 0, 10, 2)
    ring = [[2 + 2 * R * math.cos(a), 2 + 2 * R * math.sin(a)] for a in np.arange(6) * math.pi / 3]
    far_ring = [[2 + 2.5 * math.cos(a), 2 + 2.5 * math.sin(a)] for a in np.arange(20) * 0.3]
    crowd = np.array([[[2.0, 2.0], *ring, *far_ring]])
    yield "crowd", crowd, box(-1, -1, 5, 5)
    yield "far from origin", dense[:1] + 1.0e4, box(1e4, 1e4, 1e4 + 4, 1e4 + 3.5)
    lattice = (0.5 + 0.5 * grid[None]).astype(float)  # robots exactly on cell borders
    yield "lattice", lattice, box(0, 0, 5, 4)


@pytest.mark.parametrize("occupancy", [0.3, 2.0, 10.0])
def test_grid_culling_agrees_with_reference(monkeypatch, occupancy):
    """The numba kernel's cell culling (forced on for these small worlds, at several cell
    sizes) gives the reference readings, serial and parallel, float64 and float32."""
    from flockzoo.sim import lidar

    monkeypatch.setattr(lidar, "GRID_MIN_ROBOTS", 1)
    monkeypatch.setattr(lidar, "GRID_OCCUPANCY", occupancy)
    rng = np.random.default_rng(int(occupancy * 10))
    for name, pos, seg in _grid_worlds():
        theta = rng.uniform(-math.pi, math.pi, size=pos.shape[:2])
        for n_beams in (7, 36):
            args = (R, n_beams, RMIN, RMAX)
            ref = lidar_reference(pos, theta, seg, *args)
            for parallel in (False, True):
                got = lidar_numba(pos, theta, seg, *args, parallel=parallel)
                np.testing.assert_allclose(got, ref, atol=ATOL, rtol=0, err_msg=name)
            if name != "far from origin":  # float32 cannot hold 1e4 + small offsets
                p32, t32, s32 = (x.astype(np.float32) for x in (pos, theta, seg))
                ref32 = lidar_reference(p32, t32, s32, *args)
                got32 = lidar_numba(p32, t32, s32, *args)
                np.testing.assert_allclose(got32, ref32, atol=1e-4, err_msg=name)


@pytest.mark.parametrize("occupancy", [0.5, 3.0])
def test_grid_culling_agrees_with_dense_torch_on_many_flocks(monkeypatch, occupancy):
    """Many jittered flocks, judged by the dense torch backend (every beam against every
    disc, itself checked against the reference above): a cell skipped while one of its discs
    was still the nearest hit of some beam would show here."""
    from flockzoo.sim import lidar

    monkeypatch.setattr(lidar, "GRID_MIN_ROBOTS", 1)
    monkeypatch.setattr(lidar, "GRID_OCCUPANCY", occupancy)
    rng = np.random.default_rng(99)
    grid = np.stack(np.meshgrid(np.arange(9), np.arange(7), indexing="ij"), -1).reshape(-1, 2)
    for _ in range(4):
        pitch = rng.uniform(2.2 * R, 0.6)
        pos = 0.5 + pitch * grid + rng.uniform(-0.1, 0.1, size=(16, 63, 2)) * (pitch - 2 * R)
        theta = rng.uniform(-math.pi, math.pi, size=(16, 63))
        seg = box(0, 0, 0.5 + 9 * pitch, 0.5 + 7 * pitch)
        dense = lidar_torch(*(torch.from_numpy(x) for x in (pos, theta, seg)), R, 36, RMIN, RMAX)
        got = lidar_numba(pos, theta, seg, R, 36, RMIN, RMAX)
        np.testing.assert_allclose(got, dense.numpy(), atol=ATOL, rtol=0)


def test_grid_culling_with_a_robot_not_finite(monkeypatch):
    """A NaN robot stays out of the grid: it reads NaN, the others read as if it were absent."""
    from flockzoo.sim import lidar

    monkeypatch.setattr(lidar, "GRID_MIN_ROBOTS", 1)
    rng = np.random.default_rng(4)
    pos, theta, seg = random_world(rng, 1, 12, R, 4.0, 0)
    with_nan = pos.copy()
    with_nan[0, 5] = np.nan
    out = lidar_numba(with_nan, theta, seg, R, 36, RMIN, RMAX)
    assert np.isnan(out[0, 5]).all()
    keep = np.delete(np.arange(12), 5)
    ref = lidar_reference(pos[:, keep], theta[:, keep], seg, R, 36, RMIN, RMAX)
    np.testing.assert_allclose(out[:, keep], ref, atol=ATOL)


def test_float32_matches_reference():
    rng = np.random.default_rng(3)
    pos, theta, seg = random_world(rng, 2, 8, R, 3.0, 2)
    ref = lidar_reference(pos, theta, seg, R, 36, RMIN, RMAX)
    p32, t32, s32 = (x.astype(np.float32) for x in (pos, theta, seg))
    for parallel in (False, True):
        out = lidar_numba(p32, t32, s32, R, 36, RMIN, RMAX, parallel=parallel)
        assert out.dtype == np.float32
        np.testing.assert_allclose(out, ref, atol=1e-4)
    for backend in ("torch", "numba", "auto"):
        out = cast_lidar(
            *(torch.from_numpy(x) for x in (p32, t32, s32)), R, 36, RMIN, RMAX, backend=backend
        )
        assert out.dtype == torch.float32
        np.testing.assert_allclose(out.numpy(), ref, atol=1e-4)


@pytest.mark.parametrize("grid_min", [1, 10**9], ids=["grid", "dense"])
def test_float32_inputs_are_computed_in_float64(monkeypatch, grid_min):
    """numba's float() keeps a float32 a float32, and a beam direction computed from a float32
    heading is off by ~1e-7, which a grazing ray turns into ~1e-5 m. A float32 world's readings
    must be the float64 reference's on the same (float32) numbers, rounded once."""
    from flockzoo.sim import lidar

    monkeypatch.setattr(lidar, "GRID_MIN_ROBOTS", grid_min)
    rng = np.random.default_rng(32)
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10), indexing="ij"), -1).reshape(-1, 2)
    p32 = (0.5 + 0.35 * grid + rng.uniform(-0.05, 0.05, size=(3, 100, 2))).astype(np.float32)
    t32 = rng.uniform(-math.pi, math.pi, size=(3, 100)).astype(np.float32)
    s32 = box(0, 0, 4.5, 4.0).astype(np.float32)
    ref = lidar_reference(*(x.astype(np.float64) for x in (p32, t32, s32)), R, 36, RMIN, RMAX)
    for parallel in (False, True):
        got = lidar_numba(p32, t32, s32, R, 36, RMIN, RMAX, parallel=parallel)
        # one float32 rounding of a reading <= 3.5 m: half an ulp is 1.2e-7
        np.testing.assert_allclose(got, ref, atol=2.5e-7, rtol=0)


def test_torch_chunks_of_worlds_match_one_pass(monkeypatch):
    from flockzoo.sim import lidar

    rng = np.random.default_rng(5)
    pos, theta, seg = (torch.from_numpy(x) for x in random_world(rng, 5, 4, R, 3.0, 2))
    whole = lidar_torch(pos, theta, seg, R, 36, RMIN, RMAX)
    monkeypatch.setattr(lidar, "TORCH_CHUNK_ELEMENTS", 1)  # one world per chunk
    torch.testing.assert_close(lidar_torch(pos, theta, seg, R, 36, RMIN, RMAX), whole)


def test_fast_atan2_error_is_within_the_culling_margin():
    angles = np.linspace(-math.pi, math.pi, 20001)
    radii = [1e-3, 1.0, 50.0]
    worst = 0.0
    for rad in radii:
        for a in angles:
            y, x = rad * math.sin(a), rad * math.cos(a)
            got = _lidar_kernels.fast_atan2(y, x)
            err = abs(math.remainder(got - math.atan2(y, x), 2 * math.pi))
            worst = max(worst, err)
    assert worst < 2e-6 < _lidar_kernels.ATAN_TOL


# ---------------------------------------------------------------------------------------------
# culling is exact: the kernels equal the unculled judge bit for bit
# ---------------------------------------------------------------------------------------------


def assert_culling_exact(pos, theta, seg, radius, n_beams, rmin, rmax):
    """lidar_numba, dense and grid scan, serial and parallel, float64 and float32, equals
    `lidar_unculled` (every beam against every object, the kernels' arithmetic) exactly."""
    from flockzoo.sim import lidar

    seg = np.asarray(seg, dtype=np.float64).reshape(-1, 4)
    for dtype in (np.float64, np.float32):
        p, t, s = (np.asarray(x).astype(dtype) for x in (pos, theta, seg))
        want = lidar_unculled(p, t, s, radius, n_beams, rmin, rmax)
        for grid_min in (lidar.GRID_MIN_ROBOTS, 1):
            with pytest.MonkeyPatch.context() as patch:
                patch.setattr(lidar, "GRID_MIN_ROBOTS", grid_min)
                for parallel in (False, True):
                    got = lidar_numba(p, t, s, radius, n_beams, rmin, rmax, parallel=parallel)
                    assert np.array_equal(got, want, equal_nan=True), (dtype, grid_min, parallel)


def _boundary_distances(radius, n_beams):
    """Centre distances [m] at which a disc's culling interval is 0.5, 1.5 and 3.5 beam
    spacings wide (where the dense scan switches between its one-beam, three-beam, window
    and interval tests), each just inside, on and just outside."""
    scale = n_beams / (2 * math.pi)
    margin = _lidar_kernels.ATAN_TOL * scale + _lidar_kernels.BEAM_EPS
    out = []
    for half in (0.5, 1.5, _lidar_kernels.WINDOW_HALF + 0.5):
        d = math.sqrt((radius * scale / (half - margin)) ** 2 + radius**2)
        out += [d * (1 - 1e-12), d, d * (1 + 1e-12)]
    return out


@pytest.mark.parametrize("n_beams", [1, 6, 7, 8, 36, 64, 65, 360])
def test_culling_is_exact_at_every_class_boundary(n_beams):
    """Discs at each width boundary of the dense scan, at angles on, between and half-way
    between beams, beside robots touching (2r, 2r +- 1e-12) and overlapping, and discs just
    at and inside range_max + r."""
    spacing = 2 * math.pi / n_beams
    rings = [d for d in _boundary_distances(R, n_beams) if d < RMAX + R]
    rings += [2 * R, 2 * R * (1 + 1e-12), 2 * R * (1 - 1e-12), 1.5 * R, RMAX + R, RMAX]
    worlds = []
    for d in rings:
        angles = [(k + f) * spacing for k in range(min(n_beams, 3)) for f in (0, 0.25, 0.5)]
        worlds.append([[0.0, 0.0]] + [[d * math.cos(a), d * math.sin(a)] for a in angles])
    size = max(len(w) for w in worlds)
    pos = np.array([w + [[50.0 + 5 * k, 50.0] for k in range(size - len(w))] for w in worlds])
    theta = np.zeros(pos.shape[:2])
    theta[:, 0] = [0.0, 1e-9, -1e-9, spacing / 2, 3.0, -7.0] * (len(worlds) // 6) + [0.0] * (
        len(worlds) % 6
    )
    assert_culling_exact(pos, theta, np.zeros((0, 4)), R, n_beams, RMIN, RMAX)


@pytest.mark.parametrize("n_beams", [7, 36, 64, 65])
def test_culling_is_exact_for_grazing_beams_and_walls_at_range(n_beams):
    """Beams grazing discs (a centre r +- 1e-12 off a beam's line), walls at range_max and a
    hair either side of it, parallel to a beam, through a corner, of zero length, and a
    robot on a wall."""
    spacing = 2 * math.pi / n_beams
    grazing = []
    for d in (0.4, 1.0, 2.5):
        for off in (R * (1 - 1e-12), R, R * (1 + 1e-12)):
            a = math.asin(off / d)
            grazing.append([d * math.cos(a + spacing), d * math.sin(a + spacing)])
    pos = np.array([[[0.0, 0.0], *grazing]])
    theta = np.zeros(pos.shape[:2])
    segments = []
    for d in (RMAX * (1 - 1e-12), RMAX, RMAX * (1 + 1e-12)):
        segments += [[d, -1.0, d, 1.0], [-1.0, -d, 1.0, -d]]
    segments += [
        [0.5, 0.0, 3.0, 0.0],  # on beam 0's line
        [-2.0, 0.5, -2.0, 0.5],  # zero length
        [-1.0, 1.0, -1.0, 2.0],  # meets the next one in a corner
        [-1.0, 2.0, 0.0, 2.0],
        [-3.0, -3.0, 3.0, 3.0 + 1e-12],  # through the robot
    ]
    assert_culling_exact(pos, theta, segments, R, n_beams, RMIN, RMAX)


@st.composite
def crowded_worlds(draw):
    """A world of up to 40 robots jittered on a grid whose pitch may be below 2r (touching and
    overlapping robots), headings anywhere in [-4 pi, 4 pi], box walls and random segments,
    a NaN robot now and then."""
    n_beams = draw(st.sampled_from([1, 5, 7, 12, 36, 64, 90]))
    side = draw(st.integers(2, 7))
    n = side * side - draw(st.integers(0, side))
    radius = draw(st.floats(0.02, 0.3))
    pitch = draw(st.floats(1.6 * radius, 8 * radius))
    range_max = draw(st.floats(0.3, 6.0))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    pos = pitch * grid + rng.uniform(-0.3, 0.3, size=(2, n, 2)) * pitch
    if draw(st.booleans()):
        pos[1, rng.integers(n)] = np.nan
    theta = rng.uniform(-4 * math.pi, 4 * math.pi, size=(2, n))
    extent = pitch * side
    seg = np.concatenate(
        [box(-pitch, -pitch, extent, extent), rng.uniform(-pitch, extent, size=(3, 4))]
    )
    return pos, theta, seg, radius, n_beams, 0.1 * radius, range_max


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(crowded_worlds())
def test_culling_is_exact_on_crowded_worlds(world):
    assert_culling_exact(*world)


# ---------------------------------------------------------------------------------------------
# dispatcher, buffers, errors
# ---------------------------------------------------------------------------------------------


def test_cast_lidar_backends_and_input_variants():
    rng = np.random.default_rng(11)
    pos, theta, seg = random_world(rng, 2, 5, R, 3.0, 2)
    ref = lidar_reference(pos, theta, seg, R, 36, RMIN, RMAX)
    tp, tt, ts = (torch.from_numpy(x) for x in (pos, theta, seg))
    for backend in LIDAR_BACKENDS:
        out = cast_lidar(tp, tt, ts, R, 36, RMIN, RMAX, backend=backend)
        assert out.dtype == torch.float64 and out.device == tp.device
        np.testing.assert_allclose(out.numpy(), ref, atol=ATOL, err_msg=backend)
    # Non-contiguous, grad-requiring and mixed-dtype inputs are accepted.
    tp_t = tp.transpose(0, 1).contiguous().transpose(0, 1).requires_grad_(True)
    assert not tp_t.is_contiguous()
    out = cast_lidar(tp_t, tt.float(), ts.float(), R, 36, RMIN, RMAX)
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5)


def test_lidar_numba_writes_into_out():
    rng = np.random.default_rng(2)
    pos, theta, seg = random_world(rng, 2, 4, R, 3.0, 1)
    out = np.full((2, 4, 36), -1.0)
    got = lidar_numba(pos, theta, seg, R, 36, RMIN, RMAX, out)
    assert got is out
    np.testing.assert_allclose(out, lidar_reference(pos, theta, seg, R, 36, RMIN, RMAX), atol=ATOL)
    with pytest.raises(ValueError, match="out must be"):
        lidar_numba(pos, theta, seg, R, 36, RMIN, RMAX, np.empty((2, 4, 35)))
    with pytest.raises(ValueError, match="out must be"):
        lidar_numba(pos, theta, seg, R, 36, RMIN, RMAX, np.empty((2, 4, 36), np.float32))


def test_non_finite_pose_reads_nan_in_numba_and_does_not_hang():
    pos = np.array([[[np.nan, 0.0], [1.0, 0.0]]])
    out = lidar_numba(pos, np.zeros((1, 2)), box(-2, -2, 2, 2), R, 36, RMIN, RMAX)
    assert np.isnan(out[0, 0]).all()
    assert np.isfinite(out[0, 1]).all()


GOOD = dict(pos=np.zeros((1, 2, 2)), theta=np.zeros((1, 2)), segments=np.zeros((1, 4)))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(pos=np.zeros((1, 2, 3))), r"pos must have shape \(B, n, 2\)"),
        (dict(pos=np.zeros((2, 2))), r"pos must have shape \(B, n, 2\)"),
        (dict(theta=np.zeros((1, 3))), r"theta must have shape \(B, n\)"),
        (dict(theta=np.zeros((1, 2, 1))), r"theta must have shape \(B, n\)"),
        (dict(segments=np.zeros((2, 3))), r"segments must have shape \(S, 4\)"),
        (dict(segments=np.zeros(4)), r"segments must have shape \(S, 4\)"),
        (dict(n_beams=0), "n_beams must be a positive int"),
        (dict(n_beams=3.0), "n_beams must be a positive int"),
        (dict(radius=-0.1), "radius must be finite and >= 0"),
        (dict(range_min=2.0, range_max=1.0), "range_min <= range_max"),
        (dict(range_min=-1.0), "range_min <= range_max"),
        (dict(range_max=math.inf), "range_min <= range_max"),
    ],
)
def test_bad_input_raises_clear_value_error(change, message):
    kw = dict(GOOD, radius=R, n_beams=8, range_min=RMIN, range_max=RMAX) | change
    with pytest.raises(ValueError, match=message):
        lidar_reference(**kw)
    with pytest.raises(ValueError, match=message):
        lidar_numba(**kw)
    tkw = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in kw.items()}
    with pytest.raises(ValueError, match=message):
        lidar_torch(**tkw)
    with pytest.raises(ValueError, match=message):
        cast_lidar(**tkw)


def test_bad_dtype_and_backend_raise_value_error():
    with pytest.raises(ValueError, match="float32 or float64"):
        lidar_numba(
            np.zeros((1, 2, 2), dtype=np.int64),
            np.zeros((1, 2)),
            np.zeros((0, 4)),
            R,
            8,
            RMIN,
            RMAX,
        )
    t = (torch.zeros(1, 2, 2), torch.zeros(1, 2), torch.zeros(0, 4))
    with pytest.raises(ValueError, match="float32 or float64"):
        lidar_torch(t[0].long(), t[1], t[2], R, 8, RMIN, RMAX)
    with pytest.raises(ValueError, match=r"unknown LiDAR backend 'cuda'.*auto, numba, torch"):
        cast_lidar(*t, R, 8, RMIN, RMAX, backend="cuda")


def test_lidar_spec_passes_the_sensor_by_name():
    """A LidarSpec from a config is that config's sensor, and its fields are the public
    functions' argument names: ``**spec._asdict()`` gives the same scan as positional values."""
    config = FlockConfig(lidar_beams=24, lidar_range_min=0.2, lidar_range_max=2.5)
    spec = LidarSpec.from_config(config)
    assert spec == (config.robot_radius, 24, 0.2, 2.5)
    assert isinstance(spec.n_beams, int) and isinstance(spec.range_max, float)
    rng = np.random.default_rng(4)
    pos = torch.from_numpy(rng.uniform(-1.5, 1.5, (2, 9, 2)))
    theta = torch.from_numpy(rng.uniform(-math.pi, math.pi, (2, 9)))
    seg = torch.tensor([[-2.0, -2.0, 2.0, -2.0], [2.0, -2.0, 2.0, 2.0]], dtype=torch.float64)
    for backend in ("numba", "torch", "reference"):
        by_name = cast_lidar(pos, theta, seg, **spec._asdict(), backend=backend)
        positional = cast_lidar(pos, theta, seg, config.robot_radius, 24, 0.2, 2.5, backend)
        torch.testing.assert_close(by_name, positional, atol=0, rtol=0)
        assert by_name.shape == (2, 9, 24)
