"""Random configs and random scenario files: a clean error naming the input, or a sane world.

For every generated input exactly one of two things may happen: construction succeeds and a
few steps give finite observations and rewards within the documented bounds, or a
``TypeError``/``ValueError`` names the offending field or file. Any other exception type, a
hang or a non-finite number fails.
"""

from __future__ import annotations

import json
import math

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flockzoo import scenarios
from flockzoo.batched import BatchedFlock
from flockzoo.config import FIELD_SPECS, FlockConfig
from tests.helpers import deadline

N = 4
STEPS = 3


ANY_VALUE = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4),
)


def near_default(name: str) -> st.SearchStrategy:
    """Values of the field's own type around its default (in and out of range)."""
    default = getattr(FlockConfig(), name)
    spec = FIELD_SPECS[name]
    if spec.kind is bool:
        return st.booleans()
    if spec.kind is int:
        return st.integers(-2, 2 * default + 2)
    if spec.kind is str:
        return st.one_of(st.sampled_from(spec.choices), st.text(max_size=6))
    scale = abs(default) or 1.0
    return st.one_of(st.just(default), st.floats(-0.2 * scale, 2.0 * scale, allow_nan=False))


PLAUSIBLE = st.fixed_dictionaries({}, optional={name: near_default(name) for name in FIELD_SPECS})
CONFIGS = st.one_of(
    PLAUSIBLE,  # often valid: exercises the stepping branch
    st.tuples(PLAUSIBLE, st.sampled_from(sorted(FIELD_SPECS)), ANY_VALUE).map(
        lambda t: {**t[0], t[1]: t[2]}  # one field anything at all
    ),
)


def run_a_few_steps(core: BatchedFlock, config: FlockConfig) -> None:
    obs = core.reset(seed=0)
    low, high = core.layout.bounds(config)
    actions = torch.linspace(-1, 1, N * 2).reshape(1, N, 2)
    for _ in range(STEPS):
        assert torch.isfinite(obs).all()
        assert (obs.numpy() >= low - 1e-5).all() and (obs.numpy() <= high + 1e-5).all()
        result = core.step(actions)
        obs = result.obs
        reward = result.reward
        assert torch.isfinite(reward).all()
        # the capped paper reward plus the progress and contact terms added after the cap
        progress_bound = abs(config.reward_progress) * 1.01 + 1e-6
        assert (reward <= config.reward_max + progress_bound + 1e-3).all()
        assert torch.isfinite(result.info_table).all()


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(CONFIGS)
def test_random_config_constructs_cleanly_or_names_the_field(options):
    try:
        config = FlockConfig(**options)
    except (TypeError, ValueError) as error:
        message = str(error)
        assert "FlockConfig" in message
        assert any(name in message for name in options), message
        return
    for name, spec in FIELD_SPECS.items():
        assert type(getattr(config, name)) is spec.kind
    with deadline():
        try:
            core = BatchedFlock(1, N, "open", config=config, backend="torch")
        except ValueError as error:  # the population cannot fit robots of this size
            assert "scenario" in str(error) or "spawn" in str(error), str(error)
            return
        run_a_few_steps(core, config)


COORD = st.one_of(
    st.floats(-30, 30, allow_nan=False),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**30), 10**30),
)
POINT = st.lists(COORD, min_size=2, max_size=3)
RING = st.lists(POINT, min_size=0, max_size=6)
GEOMETRY = st.one_of(
    st.fixed_dictionaries(
        {"type": st.just("Polygon"), "coordinates": st.lists(RING, min_size=0, max_size=2)}
    ),
    st.fixed_dictionaries({"type": st.just("LineString"), "coordinates": RING}),
    st.fixed_dictionaries({"type": st.sampled_from(["Point", "Bogus"]), "coordinates": POINT}),
    ANY_VALUE,
)
FEATURE = st.fixed_dictionaries(
    {
        "type": st.sampled_from(["Feature", "Feature", "feature"]),
        "properties": st.one_of(
            st.fixed_dictionaries(
                {"role": st.sampled_from(["arena", "obstacle", "path", "spawn", "x"])},
                optional={"goal_radius": ANY_VALUE},
            ),
            ANY_VALUE,
        ),
        "geometry": GEOMETRY,
    }
)
SQUARE = [[[0, 0], [20, 0], [20, 10], [0, 10], [0, 0]]]


def _valid_with(feature: dict) -> dict:
    """A valid collection plus one random feature, so files often get deep into the checks."""
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "arena"},
                "geometry": {"type": "Polygon", "coordinates": SQUARE},
            },
            {
                "type": "Feature",
                "properties": {"role": "path"},
                "geometry": {"type": "LineString", "coordinates": [[2, 5], [18, 5]]},
            },
            feature,
        ],
    }


OBSTACLE = st.tuples(
    st.floats(-5, 25), st.floats(-5, 15), st.floats(0.01, 8), st.floats(0.01, 8)
).map(
    lambda b: {
        "type": "Feature",
        "properties": {"role": "obstacle"},
        "geometry": {
            "type": "Polygon",
            "coordinates": [
                [
                    [b[0], b[1]],
                    [b[0] + b[2], b[1]],
                    [b[0] + b[2], b[1] + b[3]],
                    [b[0], b[1] + b[3]],
                    [b[0], b[1]],
                ]
            ],
        },
    }
)

FILE_CONTENT = st.one_of(
    st.binary(max_size=200),
    st.text(max_size=200),
    st.recursive(
        ANY_VALUE,
        lambda kids: (
            st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=3), kids, max_size=3)
        ),
        max_leaves=20,
    ).map(json.dumps),
    st.fixed_dictionaries(
        {"type": st.just("FeatureCollection"), "features": st.lists(FEATURE, max_size=4)}
    ).map(lambda d: json.dumps(d, allow_nan=True)),
    FEATURE.map(lambda f: json.dumps(_valid_with(f), allow_nan=True)),
    OBSTACLE.map(lambda f: json.dumps(_valid_with(f))),  # often loads: exercises stepping
)


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(content=FILE_CONTENT, suffix=st.sampled_from([".geojson", ".json", ".wkt"]))
def test_random_scenario_file_loads_cleanly_or_names_the_file(tmp_path, content, suffix):
    path = tmp_path / f"fuzz{suffix}"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    with deadline():
        try:
            scenario = scenarios.make(path, n_agents=N)
        except (TypeError, ValueError) as error:
            assert "fuzz" in str(error), str(error)
            return
        assert np.isfinite(scenario.wall_segments()).all()
        assert math.isfinite(scenario.goal_radius) and scenario.goal_radius > 0
        try:
            core = BatchedFlock(1, N, scenario, backend="torch")
        except ValueError as error:  # too far from the origin for float32
            assert "origin" in str(error), str(error)
            return
        run_a_few_steps(core, core.config)
