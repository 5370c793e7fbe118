"""The control step: the numba and torch implementations agree with the oracle
(`tests/sim/dynamics_oracle.py`), and the physics invariants hold."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flockzoo.config import FlockConfig
from flockzoo.sim import _dynamics_kernels
from flockzoo.sim._dynamics_kernels import step_numba
from flockzoo.sim.dynamics import DynamicsParams, step_torch
from tests.sim.dynamics_oracle import step_reference

PARAMS = DynamicsParams.from_config(FlockConfig())
R = PARAMS.radius


def box_segments(size: float) -> np.ndarray:
    return np.array(
        [[0, 0, size, 0], [size, 0, size, size], [size, size, 0, size], [0, size, 0, 0]], float
    )


def dense_world(rng: np.random.Generator, worlds: int, n: int, pitch: float):
    """Robots on a jittered grid with the given pitch inside a box; never overlapping."""
    side = math.isqrt(n - 1) + 1
    cells = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    slack = (pitch - 2 * R) / 2 * 0.99
    pos = R + 0.01 + slack + cells[None] * pitch + rng.uniform(-slack, slack, (worlds, n, 2))
    size = side * pitch + 2 * (R + 0.01)
    theta = rng.uniform(-math.pi, math.pi, (worlds, n))
    return pos, theta, box_segments(size)


def run_all(pos, theta, action, u, segments):
    ref = step_reference(pos, theta, action, u, segments, PARAMS)
    fast = step_numba(pos, theta, action, u, segments, PARAMS)
    vec = step_torch(*(torch.as_tensor(x) for x in (pos, theta, action, u, segments)), PARAMS)
    return ref, fast, tuple(x.numpy() for x in vec)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    worlds=st.integers(1, 3),
    n=st.integers(1, 40),
    pitch=st.floats(2 * R + 0.001, 0.6),
    extreme=st.booleans(),
)
def test_numba_and_torch_agree_with_reference(seed, worlds, n, pitch, extreme):
    rng = np.random.default_rng(seed)
    pos, theta, segments = dense_world(rng, worlds, n, pitch)
    if extreme:
        action = rng.choice([-1.0, 1.0], (worlds, n, 2))
    else:
        action = rng.uniform(-1, 1, (worlds, n, 2))
    u = rng.uniform(0, 1, (worlds, n))
    ref, fast, vec = run_all(pos, theta, action, u, segments)
    for name, a, b, c in zip(ref._fields, ref, fast, vec, strict=True):
        np.testing.assert_allclose(np.asarray(b, float), a, atol=1e-9, err_msg=f"numba {name}")
        np.testing.assert_allclose(np.asarray(c, float), a, atol=1e-9, err_msg=f"torch {name}")


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_contact_candidates_touching_and_overlapping_crowds(dtype):
    """Robots exactly at, and a hair beyond, the distance where a contact can still happen
    (2r + 2 v_max dt), touching pairs, and an overlapping crowd of 40 (more contact candidates
    than the kernel lists per robot, so it falls back to testing every robot): the compiled
    step matches the reference."""
    reach = 2 * R + 2 * PARAMS.max_speed * PARAMS.dt
    # float32 arithmetic decides knife-edge contacts (exactly at reach) differently from the
    # float64 reference, with or without candidate lists: keep its cases off the edge.
    eps = 1e-7 if dtype == np.float64 else 1e-4
    edge = [reach, 2 * R] if dtype == np.float64 else []
    pairs = []
    for k, d in enumerate([*edge, reach * (1 + eps), reach * (1 - eps), 2 * R * (1 + eps)]):
        pairs += [[1.0 + 1.5 * k, 1.0], [1.0 + 1.5 * k + d, 1.0]]
    rng = np.random.default_rng(5)
    crowd = 5.0 + rng.uniform(-0.15, 0.15, size=(40, 2))
    pos = np.array([pairs + crowd.tolist()])
    n = pos.shape[1]
    theta = np.where(np.arange(n) % 2 == 0, 0.0, math.pi)[None]  # pairs drive head on
    action = np.tile([1.0, 0.0], (1, n, 1))
    u = rng.uniform(0, 1, (1, n))
    segments = box_segments(10.0)
    args = [x.astype(dtype) for x in (pos, theta, action, u, segments)]
    ref = step_reference(*args, PARAMS)
    fast = step_numba(*args, PARAMS)
    atol = 1e-9 if dtype == np.float64 else 1e-4
    for name, a, b in zip(ref._fields, ref, fast, strict=True):
        np.testing.assert_allclose(np.asarray(b, float), a, atol=atol, err_msg=name)
    assert ref.robot_contact[0, n - 40 :].all()  # the crowd is in contact everywhere


def pairwise_min(pos: np.ndarray) -> float:
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    n = pos.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return float(d.min())


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("mode", ["random", "extreme", "zero"])
def test_no_overlap_and_inside_box_over_many_steps(backend, mode):
    rng = np.random.default_rng(1)
    pos, theta, segments = dense_world(rng, 4, 9, 2 * R + 0.02)
    size = segments[1, 0]
    if backend == "torch":
        pos, theta = (
            torch.tensor(pos, dtype=torch.float32),
            torch.tensor(theta, dtype=torch.float32),
        )
        seg = torch.tensor(segments, dtype=torch.float32)
    for _ in range(300):
        if mode == "random":
            action = rng.uniform(-1, 1, (4, 9, 2))
        elif mode == "extreme":
            action = rng.choice([-1.0, 1.0], (4, 9, 2))
        else:
            action = np.zeros((4, 9, 2))
        u = rng.uniform(0, 1, (4, 9))
        if backend == "torch":
            out = step_torch(
                pos,
                theta,
                torch.tensor(action, dtype=torch.float32),
                torch.tensor(u, dtype=torch.float32),
                seg,
                PARAMS,
            )
            pos, theta = out.pos, out.theta
            p = pos.numpy().astype(float)
        else:
            out = step_numba(pos, theta, action, u, segments, PARAMS)
            pos, theta = out.pos, out.theta
            p = pos
        assert pairwise_min(p) >= 2 * R - 1e-5
        assert (p >= R - 1e-5).all() and (p <= size - R + 1e-5).all()
        assert np.isfinite(p).all()


def test_zero_action_alone_drives_straight_at_cruise_speed():
    pos = np.array([[[1.0, 1.0]]])
    theta = np.array([[0.3]])
    out = step_numba(pos, theta, np.zeros((1, 1, 2)), np.zeros((1, 1)), np.zeros((0, 4)), PARAMS)
    step = PARAMS.cruise_speed * PARAMS.dt
    np.testing.assert_allclose(out.pos[0, 0], [1 + step * math.cos(0.3), 1 + step * math.sin(0.3)])
    assert out.theta[0, 0] == pytest.approx(0.3)
    assert out.v[0, 0] == pytest.approx(PARAMS.cruise_speed)


def test_full_forward_action_is_speed_limited():
    out = step_numba(
        np.zeros((1, 1, 2)),
        np.zeros((1, 1)),
        np.array([[[1.0, 0.0]]]),
        np.zeros((1, 1)),
        np.zeros((0, 4)),
        PARAMS,
    )
    assert out.v[0, 0] == pytest.approx(PARAMS.max_speed)


def test_head_on_robots_stop_and_turn_away():
    gap = 2 * R + 0.01
    pos = np.array([[[0.0, 0.0], [gap, 0.0]]])
    theta = np.array([[0.0, math.pi]])
    u = np.full((1, 2), 0.5)  # the centre of the spread: straight away from the contact
    forward = np.tile([1.0, 0.0], (1, 2, 1))
    out = step_reference(pos, theta, forward, u, np.zeros((0, 4)), PARAMS)
    assert out.robot_contact.all()
    np.testing.assert_allclose(out.pos, pos)
    np.testing.assert_allclose(out.v, 0.0)
    assert abs(math.remainder(out.theta[0, 0] - math.pi, 2 * math.pi)) < 1e-9
    assert abs(out.theta[0, 1]) < 1e-9


def test_wall_contact_points_new_heading_away_from_wall():
    wall = np.array([[1.0, -5.0, 1.0, 5.0]])  # vertical wall at x = 1
    pos = np.array([[[1.0 - R - 0.005, 0.0]]])
    rng = np.random.default_rng(0)
    for u in rng.uniform(0, 1, 20):
        out = step_reference(
            pos, np.zeros((1, 1)), np.zeros((1, 1, 2)), np.full((1, 1), u), wall, PARAMS
        )
        assert out.wall_contact[0, 0]
        assert math.cos(out.theta[0, 0]) < 0  # heading points away (toward -x)


def test_neighbour_law_attracts_far_and_repels_close():
    far = np.array([[[0.0, 0.0], [1.0, 0.0]]])  # d = 1.0 > spacing 0.5
    close = np.array([[[0.0, 0.0], [0.3, 0.0]]])  # d = 0.3 < spacing
    heading = np.array([[math.pi / 2, math.pi / 2]])  # both facing +y
    zero = np.zeros((1, 2, 2))
    u = np.zeros((1, 2))
    walls = np.zeros((0, 4))
    pulled = step_reference(far, heading, zero, u, walls, PARAMS)
    pushed = step_reference(close, heading, zero, u, walls, PARAMS)
    assert pulled.omega[0, 0] < 0 < pulled.omega[0, 1]  # robot 0 turns right toward +x
    assert pushed.omega[0, 0] > 0 > pushed.omega[0, 1]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize(
    ("n", "pitch", "spread"),
    [(300, 0.45, 1.0), (1000, 0.3, 1.0), (400, 0.45, 30.0), (300, 2 * R + 0.001, 1.0)],
    ids=["flock", "packed-1000", "scattered", "touching"],
)
def test_grid_neighbour_search_matches_every_pair_bit_for_bit(dtype, n, pitch, spread):
    """Worlds of `GRID_MIN_ROBOTS` robots and more find neighbours through cells; the step
    must equal the every-pair search exactly: a flock, a packed one of 1,000, robots
    scattered far wider than the grid's cell cap, and touching robots (contact candidates)."""
    rng = np.random.default_rng(n)
    pos, theta, _ = dense_world(rng, 2, n, pitch)
    pos = pos * spread
    size = float(pos.max()) + 1.0
    action = rng.uniform(-1, 1, (2, n, 2))
    u = rng.uniform(0, 1, (2, n))
    args = [x.astype(dtype) for x in (pos, theta, action, u, box_segments(size))]
    prm = tuple(float(x) for x in PARAMS)
    assert n >= _dynamics_kernels.GRID_MIN_ROBOTS
    grid, every_pair = (
        _dynamics_kernels.new_state(*args[:2]),
        _dynamics_kernels.new_state(*args[:2]),
    )
    _dynamics_kernels.step_serial(*args, prm, *grid)
    _dynamics_kernels.step_serial(*args, prm, *every_pair, 10**9)
    for name, a, b in zip(grid._fields, grid, every_pair, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    if pitch < 2 * R + 0.01:  # the touching case does exercise the contact candidates
        assert grid.robot_contact.any()


def test_grid_neighbour_search_with_a_non_finite_pose_tests_every_pair():
    """A non-finite position cannot be binned: the step falls back to the every-pair search
    and gives its result (NaN stays where it was, the others are stepped as usual)."""
    rng = np.random.default_rng(3)
    n = _dynamics_kernels.GRID_MIN_ROBOTS
    pos, theta, segments = dense_world(rng, 1, n, 0.45)
    pos[0, 7] = np.nan
    action = rng.uniform(-1, 1, (1, n, 2))
    u = rng.uniform(0, 1, (1, n))
    prm = tuple(float(x) for x in PARAMS)
    args = (pos, theta, action, u, segments)
    grid, every_pair = (
        _dynamics_kernels.new_state(pos, theta),
        _dynamics_kernels.new_state(pos, theta),
    )
    _dynamics_kernels.step_serial(*args, prm, *grid)
    _dynamics_kernels.step_serial(*args, prm, *every_pair, 10**9)
    for name, a, b in zip(grid._fields, grid, every_pair, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert np.isfinite(grid.pos[0, :7]).all()
