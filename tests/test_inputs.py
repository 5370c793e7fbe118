"""Every input is checked at the door: configs, seeds, reset options, actions, scenario files.

Each bad input must raise a ``TypeError``/``ValueError`` that names the argument (field, agent,
file) and the problem, before anything changes; nothing may hang, read without end or surface
as a raw GEOS/numpy/numba error.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import warnings
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch
from shapely.geometry import LineString, Polygon, box

import flockzoo
from flockzoo import scenarios
from flockzoo.batched import BatchedFlock
from flockzoo.config import FIELD_SPECS, FlockConfig, check_seed
from flockzoo.geometry import Scenario
from flockzoo.scenarios.loaders import MAX_FILE_BYTES, MAX_NESTING
from tests.helpers import deadline

N = 9


# --- FlockConfig -------------------------------------------------------------------------------


def test_spec_table_covers_every_field():
    assert set(FIELD_SPECS) == {f.name for f in fields(FlockConfig)}


def _wrong_types(kind: type) -> list:
    if kind is bool:
        return ["0", 1, 0.0, None]
    if kind is int:
        return [True, 2.5, "8", None]
    if kind is str:
        return [1, True, None, b"body"]
    return ["1", True, None, [1.0]]


@pytest.mark.parametrize(
    ("name", "value"),
    [(name, v) for name, spec in FIELD_SPECS.items() for v in _wrong_types(spec.kind)],
)
def test_wrong_type_names_field_value_and_allowed(name, value):
    with pytest.raises(TypeError) as info:
        FlockConfig(**{name: value})
    message = str(info.value)
    assert f"FlockConfig.{name}" in message
    assert repr(value) in message
    assert FIELD_SPECS[name].allowed() in message


@pytest.mark.parametrize(
    ("name", "value"),
    [
        (name, v)
        for name, spec in FIELD_SPECS.items()
        if spec.kind is float
        for v in (math.nan, math.inf, -math.inf, 1e300, -1e300, 10**400, -(10**400))
    ],
)
def test_non_finite_or_huge_floats_refused(name, value):
    with pytest.raises(ValueError, match=rf"FlockConfig\.{name} must be a float in"):
        FlockConfig(**{name: value})


@pytest.mark.parametrize(
    "kwargs",
    [
        {"reward_r0": math.nan},
        {"reward_progress": "1"},
        {"lidar_beams": True},
        {"state_occupancy": "0"},
        {"lidar_range_max": 1e300},
        {"lidar_beams": 100_000},
        {"max_cycles": 0},
    ],
)
def test_values_that_used_to_get_through(kwargs):
    with pytest.raises((TypeError, ValueError), match=f"FlockConfig.{next(iter(kwargs))}"):
        FlockConfig(**kwargs)


def test_numpy_numbers_become_plain_python_values():
    config = FlockConfig(lidar_beams=np.int64(24), dt=np.float32(0.05), render_beams=np.bool_(True))
    assert type(config.lidar_beams) is int and config.lidar_beams == 24
    assert type(config.dt) is float
    assert config.render_beams is True
    assert FlockConfig(reward_r0=100) == FlockConfig()  # an int is a fine float


def test_from_options_still_rejects_unknown_names():
    with pytest.raises(TypeError, match="lidar_beam"):
        FlockConfig.from_options({"lidar_beam": 8})


def test_env_rejects_bad_option_before_building():
    with pytest.raises(ValueError, match=r"FlockConfig\.reward_r0"):
        flockzoo.parallel_env(N, reward_r0=math.nan)


# --- seeds and reset options ---------------------------------------------------------------------


@pytest.mark.parametrize("seed", [-1, True, 1.5, "1", [1]])
def test_bad_seed_names_seed(seed):
    with pytest.raises((TypeError, ValueError), match="seed must be None or an int >= 0"):
        check_seed(seed)
    core = BatchedFlock(1, N)
    with pytest.raises((TypeError, ValueError), match="seed"):
        core.reset(seed=seed)
    with pytest.raises((TypeError, ValueError), match="seed"):
        BatchedFlock(1, N, seed=seed)
    env = flockzoo.parallel_env(N)
    with pytest.raises((TypeError, ValueError), match="seed"):
        env.reset(seed=seed)
    env.reset(seed=0)  # still usable


def test_numpy_int_seed_equals_python_int_seed():
    a, b = flockzoo.parallel_env(N), flockzoo.parallel_env(N)
    a.reset(seed=np.int64(3))
    b.reset(seed=3)
    np.testing.assert_array_equal(a.poses, b.poses)


def test_reset_options_unknown_key_warns_and_non_dict_raises():
    env = flockzoo.parallel_env(N)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0, options=None)
        env.reset(seed=0, options={})
    with pytest.warns(UserWarning, match=r"reset option\(s\) 'level' ignored"):
        env.reset(seed=0, options={"level": 2})
    with pytest.raises(TypeError, match="reset options must be None or a dict"):
        env.reset(seed=0, options=["level"])


def test_reset_mask_must_be_bool():
    core = BatchedFlock(2, N)
    core.reset(seed=0)
    with pytest.raises(TypeError, match="reset mask must be a bool tensor"):
        core.reset(mask=torch.tensor([1, 0]))


# --- actions -------------------------------------------------------------------------------------


def zero_actions(env):
    return {a: np.zeros(2, dtype=np.float32) for a in env.agents}


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("0.5", "not numeric"),
        (True, "not numeric"),
        ([True, 0.5], "real numbers"),
        (["1", "0"], "real numbers"),
        (np.array(["1", "0"]), "not numeric"),
        (np.array([True, False]), "not numeric"),
        (np.array([0.1, 0.2], dtype=object), "not numeric"),
        (np.array([1 + 0j, 0]), "not numeric"),
        (torch.zeros(2, requires_grad=True), "requires grad"),
        (torch.zeros(2, dtype=torch.bool), "real numbers"),
        (torch.zeros(2, device="meta"), "meta device"),
        ([[0.0, 0.0]], r"shape \(2,\)"),
    ],
)
def test_parallel_env_refuses_non_numeric_actions(bad, message):
    env = flockzoo.parallel_env(N)
    env.reset(seed=0)
    before = env.poses.copy()
    actions = zero_actions(env)
    actions["robot_3"] = bad
    with pytest.raises(ValueError, match=f"robot_3.*{message}"):
        env.step(actions)
    np.testing.assert_array_equal(env.poses, before)
    env.step(zero_actions(env))


def test_lists_tensors_and_ints_act_like_float_arrays():
    forms = [
        lambda v: v.astype(np.float32),
        lambda v: v.tolist(),
        lambda v: tuple(v.tolist()),
        lambda v: torch.from_numpy(v),
        lambda v: np.round(v).astype(np.int64),
        lambda v: torch.from_numpy(v).to(torch.bfloat16),  # the values are exact in bf16
        lambda v: torch.from_numpy(v).half(),
        lambda v: torch.from_numpy(v).to_sparse(),
    ]
    rng = np.random.default_rng(0)
    raw = {f"robot_{i}": np.round(rng.uniform(-1, 1, 2)) for i in range(N)}
    poses = []
    for form in forms:
        env = flockzoo.parallel_env(N)
        env.reset(seed=1)
        env.step({a: form(v) for a, v in raw.items()})
        poses.append(env.poses)
    for other in poses[1:]:
        np.testing.assert_array_equal(poses[0], other)


@pytest.mark.parametrize(
    ("bad", "error"),
    [
        (torch.zeros((1, N, 2), dtype=torch.bool), "dtype torch.bool"),
        (np.full((1, N, 2), "0"), "dtype <U1"),
        ([[["a", "b"]] * N], "real numbers"),
        (np.zeros((1, N, 2), dtype=np.complex64), "dtype complex64"),
        (torch.zeros((1, N, 2), device="meta"), "meta device"),
    ],
)
def test_batched_step_refuses_non_numeric_actions(bad, error):
    core = BatchedFlock(1, N)
    core.reset(seed=0)
    with pytest.raises(TypeError, match=f"action must.*{error}"):
        core.step(bad)
    core.step(torch.zeros((1, N, 2)))


def test_batched_step_takes_bf16_half_and_sparse_tensors_as_float32():
    action = torch.round(torch.rand((1, N, 2), generator=torch.Generator().manual_seed(0)) * 2 - 1)
    poses = []
    for form in (lambda a: a, lambda a: a.to(torch.bfloat16), torch.Tensor.half,
                 torch.Tensor.to_sparse):  # fmt: skip
        core = BatchedFlock(1, N)
        core.reset(seed=0)
        core.step(form(action))
        poses.append(core.world.pos.clone())
    for other in poses[1:]:
        torch.testing.assert_close(poses[0], other, rtol=0, atol=0)


def test_aec_env_refuses_bad_action_at_its_own_step():
    env = flockzoo.env(N)
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))  # robot_0
    assert env.agent_selection == "robot_1"
    for bad, message in ((np.array([np.nan, 0.0]), "not finite"), (np.zeros(3), "shape")):
        with pytest.raises(ValueError, match=f"robot_1.*{message}"):
            env.step(bad)
        assert env.agent_selection == "robot_1"
    for _ in range(N - 1):  # the same agent steps a valid action, then the cycle completes
        env.step(np.zeros(2, dtype=np.float32))
    assert env.agent_selection == "robot_0"
    assert all(math.isfinite(r) for r in env.rewards.values())
    env.step(np.zeros(2, dtype=np.float32))  # the next cycle runs too


# --- scenario files ------------------------------------------------------------------------------


def collection(arena, path=((2.0, 5.0), (18.0, 5.0)), offset=0.0) -> dict:
    def shift(points):
        return [[x + offset, y + offset] for x, y in points]

    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "arena"},
                "geometry": {"type": "Polygon", "coordinates": [shift(arena)]},
            },
            {
                "type": "Feature",
                "properties": {"role": "path"},
                "geometry": {"type": "LineString", "coordinates": shift(path)},
            },
        ],
    }


SQUARE = ((0, 0), (20, 0), (20, 10), (0, 10), (0, 0))
BOW_TIE = ((0, 0), (20, 10), (20, 0), (0, 10), (0, 0))


def write(path: Path, data) -> Path:
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "map.geojson"
    os.mkfifo(fifo)
    with deadline(), pytest.raises(ValueError, match=r"map\.geojson: not a regular file"):
        scenarios.make(fifo)


def test_symlink_to_endless_device_is_refused(tmp_path):
    link = tmp_path / "zero.geojson"
    link.symlink_to("/dev/zero")
    with deadline(), pytest.raises(ValueError, match=r"zero\.geojson: not a regular file"):
        scenarios.make(link)


def test_directory_and_oversized_file_refused(tmp_path):
    folder = tmp_path / "dir.geojson"
    folder.mkdir()
    with pytest.raises(ValueError, match="not a regular file"):
        scenarios.load_geojson(folder)
    big = tmp_path / "big.wkt"
    with big.open("wb") as handle:  # sparse: no disk use
        handle.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(ValueError, match=r"big\.wkt: .*MAX_FILE_BYTES"):
        scenarios.make(big)


def test_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        scenarios.make(tmp_path / "nope.geojson")


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("latin1.geojson", b'\xff\xfe{"type": 1}', "not UTF-8"),
        ("latin1.wkt", b"GEOMETRYCOLLECTION(\xe9)", "not UTF-8"),
        ("deep.geojson", "[" * 100_000 + "]" * 100_000, f"nested deeper than {MAX_NESTING}"),
        ("shallow_deep.geojson", "[" * 40 + "]" * 40, f"nested deeper than {MAX_NESTING}"),
        (
            "deep.wkt",
            "GEOMETRYCOLLECTION(" * 200_000 + "POINT(0 0)" + ")" * 200_000,
            f"nested deeper than {MAX_NESTING}",
        ),
        ("nan.geojson", '{"type": "FeatureCollection", "x": NaN}', "non-finite number NaN"),
        ("bad.geojson", "{not json", "not valid JSON"),
        ("bad.wkt", "POLYGON((0 0, 1", "not valid WKT"),
        ("bow.geojson", collection(BOW_TIE), "arena is invalid: Self-intersection"),
        (
            "inf.geojson",
            json.dumps(collection(SQUARE)).replace("20.0", "1e999", 1),
            "non-finite coordinate",
        ),
        (
            "bow.wkt",
            "GEOMETRYCOLLECTION(POLYGON((0 0, 20 10, 20 0, 0 10, 0 0)), LINESTRING(2 5, 18 5))",
            "arena is invalid",
        ),
    ],
)
def test_bad_file_content_names_file_and_problem(tmp_path, name, content, message):
    path = write(tmp_path / name, content)
    with deadline(), pytest.raises(ValueError, match=message) as info:
        scenarios.make(path)
    assert name in str(info.value)


def test_scenario_from_python_objects_refuses_nan_and_self_intersection():
    path = LineString([(2, 5), (18, 5)])
    spawn = box(1, 4, 3, 6)
    with pytest.raises(ValueError, match="arena polygon is invalid: Self-intersection"):
        Scenario("bow", Polygon(BOW_TIE), (), path, spawn, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # shapely warns building a NaN ring
        nan_arena = Polygon([(0, 0), (20, math.nan), (20, 10), (0, 10)])
    with pytest.raises(ValueError, match="arena has a non-finite coordinate"):
        Scenario("nan", nan_arena, (), path, spawn, 1.0)
    with pytest.raises(ValueError, match="obstacle 0 is invalid"):
        Scenario(
            "bow", box(0, 0, 20, 10), (Polygon([(5, 1), (7, 3), (7, 1), (5, 3)]),), path, spawn, 1.0
        )


def test_scenario_far_from_origin_refused_for_float32(tmp_path):
    far = write(tmp_path / "far.geojson", collection(SQUARE, offset=1e6))
    with pytest.raises(ValueError, match=r"'far': coordinates reach 1e\+06 m from the origin"):
        BatchedFlock(1, N, far)
    with pytest.raises(ValueError, match="from the origin"):
        flockzoo.parallel_env(N, write(tmp_path / "huge.geojson", collection(SQUARE, offset=1e12)))
    # the same map near the origin, or in float64, runs and the robots move
    near = write(tmp_path / "near.geojson", collection(SQUARE, offset=1000.0))
    for path, dtype in ((near, torch.float32), (far, torch.float64)):
        core = BatchedFlock(1, N, path, dtype=dtype)
        core.reset(seed=0)
        before = core.world.pos.clone()
        for _ in range(5):
            core.step(torch.ones((1, N, 2)))
        assert (core.world.pos - before).norm(dim=-1).min() > 0.05


# --- newcomers -----------------------------------------------------------------------------------


def test_scenarios_reachable_after_import_flockzoo():
    code = "import flockzoo; print(flockzoo.scenarios.names())"
    env = {**os.environ, "PYTHONPATH": str(Path(flockzoo.__file__).parent.parent)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr
    assert "open" in out.stdout
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        flockzoo.nothing  # noqa: B018


def test_human_mode_without_display_warns_once_with_hint():
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("agg")
    env = flockzoo.parallel_env(N, render_mode="human")
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            env.step(zero_actions(env))
    env.close()
    hints = [w for w in caught if "render_mode='rgb_array'" in str(w.message)]
    assert len(hints) == 1
    assert "agg" in str(hints[0].message)


def test_a_mistyped_env_option_suggests_the_nearest_name():
    import flockzoo

    with pytest.raises(TypeError, match=r"did you mean 'lidar_beams' for 'lidar_beam'"):
        flockzoo.parallel_env(lidar_beam=9)
    with pytest.raises(TypeError, match=r"did you mean 'n_agents' for 'n_agent'"):
        flockzoo.parallel_env(n_agent=9)
    with pytest.raises(TypeError) as info:
        flockzoo.parallel_env(zzz_unrelated=1)
    assert "did you mean" not in str(info.value)


@pytest.mark.parametrize("value", [10**400, 10**5000, -(10**5000)], ids=["400", "5000", "-5000"])
def test_a_huge_integer_option_is_a_short_clear_error(value):
    from flockzoo import FlockConfig

    with pytest.raises(ValueError, match=r"FlockConfig.dt must be a float in .*digits") as info:
        FlockConfig(dt=value)
    assert len(str(info.value)) < 200
