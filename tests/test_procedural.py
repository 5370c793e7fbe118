"""The ``procedural`` scenario family: deterministic per seed, varied, valid, runnable."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import flockzoo
from flockzoo import scenarios
from flockzoo.scenarios import procedural
from flockzoo.scenarios.builtin import spawn_side

RADIUS = 0.105
POPULATIONS = (9, 16, 25, 49, 100, 144, 200)


def _geometry(sc: scenarios.Scenario) -> tuple:
    """Everything a map is made of, as comparable values."""
    return (
        sc.arena.wkb,
        tuple(o.wkb for o in sc.obstacles),
        sc.path.wkb,
        sc.spawn_region.wkb,
        sc.goal_radius,
    )


def test_registered_like_the_builtins():
    names = scenarios.names()
    assert "procedural" in names
    for kind in procedural.KINDS:
        assert f"procedural_{kind}" in names


@pytest.mark.parametrize("seed", [0, 7, 123_456, procedural.EVAL_SEED_START + 3])
def test_same_seed_same_map(seed):
    a = scenarios.make("procedural", 9, seed)
    b = scenarios.make("procedural", 9, seed)
    assert _geometry(a) == _geometry(b)
    assert a.name == b.name == f"procedural_{procedural.kind_of(seed)}_s{seed}"


def test_no_global_rng():
    """The legacy global numpy state neither changes a map nor is consumed by one."""
    np.random.seed(0)  # noqa: NPY002
    a = scenarios.make("procedural", 9, 5)
    np.random.seed(1)  # noqa: NPY002
    b = scenarios.make("procedural", 9, 5)
    state = np.random.get_state()  # noqa: NPY002
    scenarios.make("procedural", 9, 6)
    assert _geometry(a) == _geometry(b)
    assert np.array_equal(np.random.get_state()[1], state[1])  # noqa: NPY002


def test_procedural_is_its_kind():
    for seed in range(10):
        kind = procedural.kind_of(seed)
        whole = scenarios.make("procedural", 16, seed)
        alone = scenarios.make(f"procedural_{kind}", 16, seed)
        assert _geometry(whole) == _geometry(alone)


def test_different_seeds_different_maps():
    maps = {_geometry(scenarios.make("procedural", 9, seed)) for seed in range(20)}
    assert len(maps) == 20
    for kind in procedural.KINDS:  # also within one kind
        maps = {_geometry(scenarios.make(f"procedural_{kind}", 9, seed)) for seed in range(5)}
        assert len(maps) == 5


def test_every_kind_appears():
    kinds = [procedural.kind_of(seed) for seed in range(40)]
    assert set(kinds) == set(procedural.KINDS)
    held_out = {procedural.kind_of(s) for s in procedural.eval_seeds(40)}
    assert held_out == set(procedural.KINDS)


@pytest.mark.parametrize("kind", procedural.KINDS)
def test_kind_has_its_shape(kind):
    sc = scenarios.make(f"procedural_{kind}", 25, 3)
    turns = len(sc.path_points()) - 2
    if kind == "corridor":
        assert not sc.obstacles and turns >= 1
    elif kind == "zigzag":
        assert not sc.obstacles and turns >= 2  # the entry bend, then one bend between two zig legs
    elif kind == "doorways":
        assert 2 <= len(sc.obstacles) <= 6 and len(sc.obstacles) % 2 == 0  # two jambs a wall
    elif kind == "field":
        assert len(sc.obstacles) >= 5
    else:  # aisles: rack rows (including those along both long walls)
        assert len(sc.obstacles) >= 3
        assert all(o.bounds[3] - o.bounds[1] <= 1.0 + 1e-9 for o in sc.obstacles)


@pytest.mark.parametrize("n", POPULATIONS)
def test_sized_to_the_population(n):
    """Spawn square as the built-ins; path ``uniform(8, 10.5) + side / 2`` m, within 0.5 m
    below and 2.5 m above (a doorway's diagonals, an aisle map's turn)."""
    side = spawn_side(n, RADIUS)
    for seed in range(10):
        sc = scenarios.make("procedural", n, seed)
        minx, miny, maxx, maxy = sc.spawn_region.bounds
        assert maxx - minx == pytest.approx(side) and maxy - miny == pytest.approx(side)
        assert sc.spawn_region.buffer(-1e-9).within(sc.free_space)
        length = sc.path.length
        assert 8.0 + 0.5 * side - 0.5 <= length <= 10.5 + 0.5 * side + 2.5 + 1e-6
        assert sc.max_agents >= n
        assert max(abs(v) for v in sc.bounds) < 100.0  # near the origin


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.one_of(st.integers(0, 2**31), st.integers(0, 2**63)),
    n=st.sampled_from(POPULATIONS),
)
def test_every_draw_valid(seed, n):
    sc = scenarios.make("procedural", n, seed)  # make() validates for n
    sc.validate(n, RADIUS)
    assert sc.path.distance(sc.free_space.boundary) >= RADIUS
    assert shapely.is_valid(sc.arena)
    assert sc.goal_region.intersects(sc.free_space)


def test_other_robot_radius():
    sc = scenarios.make("procedural", 25, 11, robot_radius=0.2)
    sc.validate(25, 0.2)


def test_copies_are_equal():
    sc = scenarios.make("procedural", 9, 2)
    assert _geometry(pickle.loads(pickle.dumps(sc))) == _geometry(sc)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="seed"):
        scenarios.make("procedural", 9, -1)
    with pytest.raises(ValueError, match="seed"):
        procedural.kind_of(-3)
    with pytest.raises(ValueError, match="unknown procedural kind 'maze'"):
        procedural.build_kind("maze", 9, 0, RADIUS)
    with pytest.raises(ValueError, match="start must be >= EVAL_SEED_START"):
        procedural.eval_seeds(4, start=10)
    with pytest.raises(ValueError, match="count"):
        procedural.eval_seeds(0)


def test_gives_up_with_a_clear_error(monkeypatch):
    def never(n_agents, robot_radius, rng, name):
        raise procedural._Redraw("always too close")

    monkeypatch.setitem(procedural.DRAWERS, "zigzag", never)
    with pytest.raises(ValueError, match=r"no valid map for seed 4.*24 draws.*always too close"):
        procedural.build_kind("zigzag", 9, 4, RADIUS)


def test_redraws_deterministically(monkeypatch):
    """A failed draw is replaced by the next stream's draw, the same one every time."""
    real = procedural.DRAWERS["field"]
    calls = []

    def flaky(n_agents, robot_radius, rng, name):
        calls.append(rng.bit_generator.seed_seq.spawn_key)
        if len(calls) % 2 == 1:
            raise procedural._Redraw("first draw refused")
        return real(n_agents, robot_radius, rng, name)

    monkeypatch.setitem(procedural.DRAWERS, "field", flaky)
    a = procedural.build_kind("field", 9, 8, RADIUS)
    b = procedural.build_kind("field", 9, 8, RADIUS)
    assert calls == [(1,), (2,), (1,), (2,)]
    assert _geometry(a) == _geometry(b)


def test_eval_seeds_are_held_out():
    seeds = procedural.eval_seeds(5)
    assert seeds == list(range(1_000_000, 1_000_005))


def test_short_episode_through_parallel_env():
    env = flockzoo.parallel_env(n_agents=9, scenario="procedural", scenario_seed=17, max_cycles=20)
    observations, _ = env.reset(seed=0)
    assert len(observations) == 9
    steps = 0
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, _, _, _ = env.step(actions)
        assert all(np.isfinite(r) for r in rewards.values())
        steps += 1
    assert steps == 20
    env.close()
