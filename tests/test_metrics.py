"""flockzoo.metrics against slow, obviously-correct references (numpy loops, shapely)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPoint

from flockzoo import metrics
from flockzoo.metrics import (
    alignment,
    alignment_per_robot,
    centroid,
    cohesion,
    flock_metrics,
    group_area,
    min_pairwise_distance,
    polarization,
    step_length,
)

# --------------------------------------------------------------------------------------------
# slow references: one world at a time, one robot at a time
# --------------------------------------------------------------------------------------------


def ref_alignment(theta: np.ndarray, path_angle: np.ndarray) -> float:
    return sum(math.cos(t - p) for t, p in zip(theta, path_angle, strict=True)) / len(theta)


def ref_polarization(theta: np.ndarray) -> float:
    cx = sum(math.cos(t) for t in theta) / len(theta)
    sy = sum(math.sin(t) for t in theta) / len(theta)
    return math.sqrt(cx * cx + sy * sy)


def ref_cohesion(pos: np.ndarray) -> float:
    cx, cy = pos[:, 0].mean(), pos[:, 1].mean()
    return sum(math.hypot(x - cx, y - cy) for x, y in pos) / len(pos)


def ref_min_distance(pos: np.ndarray) -> float:
    best = math.inf
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            best = min(best, math.dist(pos[i], pos[j]))
    return best


def ref_area(pos: np.ndarray) -> float:
    return MultiPoint([tuple(p) for p in pos]).convex_hull.area


def _random(b: int, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 10 - 5
    theta = (torch.rand(b, n, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    path_angle = (torch.rand(b, n, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    return pos, theta, path_angle


# --------------------------------------------------------------------------------------------
# agreement with the references
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 9, 40, 100])
def test_matches_references_on_random_flocks(n: int) -> None:
    pos, theta, path_angle = _random(4, n, seed=n)
    out = flock_metrics(pos, theta, path_angle)
    for b in range(4):
        p, t, a = pos[b].numpy(), theta[b].numpy(), path_angle[b].numpy()
        assert out["alignment"][b].item() == pytest.approx(ref_alignment(t, a), abs=1e-12)
        assert out["polarization"][b].item() == pytest.approx(ref_polarization(t), abs=1e-12)
        assert out["cohesion"][b].item() == pytest.approx(ref_cohesion(p), abs=1e-12)
        assert out["group_area"][b].item() == pytest.approx(ref_area(p), abs=1e-9)
        assert out["min_distance"][b].item() == pytest.approx(ref_min_distance(p), rel=1e-12)


def test_per_robot_alignment_matches_reference() -> None:
    _, theta, path_angle = _random(3, 7, seed=1)
    got = alignment_per_robot(theta, path_angle)
    want = np.cos(theta.numpy() - path_angle.numpy())
    np.testing.assert_allclose(got.numpy(), want, atol=1e-12)
    np.testing.assert_allclose(alignment(theta, path_angle).numpy(), want.mean(1), atol=1e-12)


def test_torch_min_distance_path_matches_kernel() -> None:
    """The path used on non-CPU devices agrees with the compiled CPU kernel."""
    for n in (2, 9, 64):
        pos, _, _ = _random(5, n, seed=n)
        torch.testing.assert_close(
            metrics._min_pairwise_distance_torch(pos), min_pairwise_distance(pos)
        )


@pytest.mark.parametrize("n", [metrics.SWEEP_MIN_ROBOTS, 300, 1000])
def test_min_distance_sweep_equals_every_pair_exactly(n: int) -> None:
    """The x-order sweep of large worlds gives the pair loop's minimum to the last bit: random
    flocks, a lattice (many equal x and equal distances), and worlds with NaN and inf."""
    pos, _, _ = _random(3, n, seed=n)
    lattice = np.stack(np.meshgrid(np.arange(n), [0.0]), -1).reshape(-1, 2)[:n] * 0.3
    broken = pos[0].numpy().copy()
    broken[[1, 5], 0], broken[7, 1] = np.nan, np.inf
    worlds = np.concatenate([pos.numpy(), lattice[None], broken[None]])
    np.testing.assert_array_equal(
        metrics.min_distances(worlds), metrics.min_distances_every_pair(worlds)
    )


@pytest.mark.parametrize("n", [3, 9, metrics.SWEEP_MIN_ROBOTS, 100, 300])
def test_one_sort_for_area_and_min_distance_gives_both_kernels_numbers_exactly(n: int) -> None:
    """`hull_areas_and_min_distances` (the task steps' one sort per world) equals
    `hull_areas` and the every-pair minimum to the last bit: random flocks, a lattice (equal
    x in runs, collinear rows, equal distances), duplicates, and worlds with NaN and inf."""
    pos, _, _ = _random(3, n, seed=n)
    side = math.ceil(math.sqrt(n))
    lattice = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * 0.3
    doubled = pos[1].numpy().copy()
    doubled[n // 2 :] = doubled[: n - n // 2]  # every point twice (or nearly)
    broken = pos[0].numpy().copy()
    broken[[1, 2], 0], broken[0, 1] = np.nan, np.inf
    worlds = np.concatenate([pos.numpy(), lattice[None], doubled[None], broken[None]])
    areas, closest = metrics.hull_areas_and_min_distances(worlds)
    np.testing.assert_array_equal(areas, metrics.hull_areas(worlds))
    np.testing.assert_array_equal(closest, metrics.min_distances_every_pair(worlds))


_coord = st.one_of(
    st.integers(-3, 3).map(float),  # small grid: duplicates and collinear points are common
    st.floats(-50, 50, allow_nan=False, allow_infinity=False, width=64),
)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.integers(1, 3).flatmap(
        lambda b: st.integers(1, 12).flatmap(
            lambda n: st.lists(
                st.lists(st.tuples(_coord, _coord), min_size=n, max_size=n),
                min_size=b,
                max_size=b,
            )
        )
    )
)
def test_area_and_min_distance_property(worlds: list[list[tuple[float, float]]]) -> None:
    pos = torch.tensor(worlds, dtype=torch.float64)  # (B, n, 2)
    area = group_area(pos)
    dmin = min_pairwise_distance(pos)
    for b, pts in enumerate(worlds):
        p = np.asarray(pts)
        want = ref_area(p)
        assert area[b].item() == pytest.approx(want, rel=1e-9, abs=1e-9)
        assert dmin[b].item() == pytest.approx(ref_min_distance(p), rel=1e-12)
        assert area[b].item() >= 0.0


# --------------------------------------------------------------------------------------------
# known values
# --------------------------------------------------------------------------------------------


def test_all_aligned_gives_one() -> None:
    theta = torch.full((2, 9), 0.7)
    assert torch.allclose(alignment(theta, theta.clone()), torch.ones(2))
    assert torch.allclose(polarization(theta), torch.ones(2))


def test_opposite_headings_have_zero_polarization() -> None:
    theta = torch.tensor([[0.0, math.pi], [0.3, 0.3 + math.pi]])
    assert torch.allclose(polarization(theta), torch.zeros(2), atol=1e-6)
    # four headings a quarter turn apart cancel too
    quarter = torch.tensor([[0.0, math.pi / 2, math.pi, 3 * math.pi / 2]])
    assert polarization(quarter).item() == pytest.approx(0.0, abs=1e-6)


def test_backwards_flock_has_alignment_minus_one_but_full_polarization() -> None:
    theta = torch.zeros(1, 5)
    path = torch.full((1, 5), math.pi)
    assert alignment(theta, path).item() == pytest.approx(-1.0)
    assert polarization(theta).item() == pytest.approx(1.0)


def test_square_area_cohesion_and_spacing() -> None:
    square = torch.tensor([[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]])
    assert group_area(square).item() == 4.0
    assert centroid(square).tolist() == [[1.0, 1.0]]
    assert cohesion(square).item() == pytest.approx(math.sqrt(2))
    assert min_pairwise_distance(square).item() == pytest.approx(2.0)
    # an interior point changes nothing but the spacing
    with_centre = torch.cat([square, torch.tensor([[[1.0, 1.0]]])], dim=1)
    assert group_area(with_centre).item() == 4.0
    assert min_pairwise_distance(with_centre).item() == pytest.approx(math.sqrt(2))


@pytest.mark.parametrize(
    "pts",
    [
        [[0.0, 0.0]],
        [[0.0, 0.0], [1.0, 1.0]],
        [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]],  # collinear
        [[1.0, 5.0], [1.0, -2.0], [1.0, 0.0]],  # vertical line, equal x
        [[0.5, 0.5]] * 4,  # coincident
    ],
)
def test_degenerate_hulls_have_zero_area(pts: list[list[float]]) -> None:
    assert group_area(torch.tensor([pts])).item() == 0.0


def test_single_robot() -> None:
    pos = torch.tensor([[[3.0, 4.0]], [[-1.0, 2.0]]])
    theta = torch.tensor([[0.5], [2.0]])
    out = flock_metrics(pos, theta, theta)
    assert out["cohesion"].tolist() == [0.0, 0.0]
    assert out["group_area"].tolist() == [0.0, 0.0]
    assert torch.isinf(out["min_distance"]).all()
    assert out["alignment"].tolist() == [1.0, 1.0]
    assert torch.allclose(out["polarization"], torch.ones(2))
    assert torch.isinf(metrics._min_pairwise_distance_torch(pos)).all()


def test_step_length() -> None:
    prev = torch.zeros(2, 3, 2)
    pos = torch.tensor([[[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]], [[0.0, -2.0], [1.0, 1.0], [0, 0]]])
    got = step_length(prev, pos)
    assert got.shape == (2, 3)
    torch.testing.assert_close(got, torch.tensor([[5.0, 0.0, 1.0], [2.0, math.sqrt(2), 0.0]]))


# --------------------------------------------------------------------------------------------
# shapes, dtypes, devices, errors
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shapes_and_dtypes(dtype: torch.dtype) -> None:
    b, n = 3, 6
    pos = torch.rand(b, n, 2, dtype=dtype)
    theta = torch.rand(b, n, dtype=dtype)
    out = flock_metrics(pos, theta, theta)
    assert set(out) == {"alignment", "polarization", "cohesion", "group_area", "min_distance"}
    for value in out.values():
        assert value.shape == (b,)
        assert value.dtype == dtype
    assert alignment_per_robot(theta, theta).shape == (b, n)
    assert centroid(pos).shape == (b, 2)
    assert step_length(pos, pos).shape == (b, n)


def test_empty_batch() -> None:
    pos = torch.zeros(0, 4, 2)
    assert group_area(pos).shape == (0,)
    assert min_pairwise_distance(pos).shape == (0,)


@pytest.mark.parametrize(
    ("fn", "args"),
    [
        (group_area, (torch.zeros(4, 2),)),
        (min_pairwise_distance, (torch.zeros(2, 4, 3),)),
        (cohesion, (torch.zeros(2, 0, 2),)),
        (polarization, (torch.zeros(2, 3, 1),)),
        (alignment, (torch.zeros(2, 3), torch.zeros(2, 4))),
        (step_length, (torch.zeros(2, 3, 2), torch.zeros(2, 4, 2))),
        (flock_metrics, (torch.zeros(2, 3, 2), torch.zeros(2, 4), torch.zeros(2, 4))),
        (polarization, (torch.zeros(2, 3, dtype=torch.int64),)),
    ],
)
def test_bad_shapes_raise(fn: Callable[..., object], args: tuple[torch.Tensor, ...]) -> None:
    with pytest.raises(ValueError, match="must"):
        fn(*args)


def test_non_tensor_raises() -> None:
    with pytest.raises(TypeError, match=r"torch\.Tensor"):
        group_area(np.zeros((1, 3, 2)))  # type: ignore[arg-type]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu() -> None:
    pos, theta, path_angle = _random(8, 30, seed=3)
    cpu = flock_metrics(pos, theta, path_angle)
    gpu = flock_metrics(pos.cuda(), theta.cuda(), path_angle.cuda())
    for key, value in gpu.items():
        assert value.device.type == "cuda"
        torch.testing.assert_close(value.cpu(), cpu[key])
