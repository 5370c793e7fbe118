"""Scripted controllers: physics invariants through both envs, numpy == torch, seeding, and
the perception rules on hand-built scans."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import shapely
import torch

import flockzoo
from flockzoo.baselines import (
    NAMES,
    POLICIES,
    BoidsParams,
    Sensing,
    VicsekParams,
    boids,
    make_policy,
    path_follower,
    perception,
    policy_factory,
    vicsek,
)
from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.task import ObservationLayout
from tests.test_batched import check_invariants

torch.set_num_threads(1)

N = 9
SENSING = Sensing()
LAYOUT = SENSING.layout


@functools.cache
def core(
    scenario: str = "open", num_envs: int = 2, max_cycles: int = 40, lookahead: float = 0.0
) -> BatchedFlock:
    return BatchedFlock(
        num_envs=num_envs,
        n_agents=N,
        scenario=scenario,
        max_cycles=max_cycles,
        path_lookahead=lookahead,
    )


def lookahead_for(name: str) -> float:
    """The env's path_lookahead a controller needs (`lookahead_boids` steers by it)."""
    return 4.0 if name == "lookahead_boids" else 0.0


def scan(ranges_m: dict[int, float] | None = None, heading_error: float = 0.0) -> np.ndarray:
    """A hand-built observation: every beam free (range_max) except ``ranges_m`` {beam: m}."""
    obs = np.zeros(LAYOUT.size, dtype=np.float32)
    obs[LAYOUT.lidar] = 1.0
    for beam, r in (ranges_m or {}).items():
        obs[beam] = r / SENSING.range_max
    obs[LAYOUT.speed] = 0.5
    obs[LAYOUT.heading_error_sin] = math.sin(heading_error)
    obs[LAYOUT.heading_error_cos] = math.cos(heading_error)
    return obs


# --- through the batched core and the PettingZoo env ---------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_controller_keeps_invariants_and_finishes_on_batched_core(name):
    flock = core("corridor", lookahead=lookahead_for(name))
    policy = make_policy(name, flock.config, seed=1)
    obs = flock.reset(seed=5)
    for _ in range(flock.config.max_cycles):
        action = policy(obs, flock.state())
        assert action.shape == (flock.num_envs, N, 2) and isinstance(action, torch.Tensor)
        assert bool((action.abs() <= 1).all())
        result = flock.step(action)
        obs = result.obs
        check_invariants(flock, obs)
        if bool((result.terminated | result.truncated).all()):
            break
    assert bool((result.terminated | result.truncated).all()), "episode did not end"


@pytest.mark.parametrize("name", NAMES)
def test_controller_drives_pettingzoo_env_per_agent_like_stacked(name):
    env = flockzoo.parallel_env(N, "open", max_cycles=30, path_lookahead=lookahead_for(name))
    per_agent = make_policy(name, env.config, seed=2)
    stacked = make_policy(name, env.config, seed=2)
    observations, _ = env.reset(seed=3)
    steps = 0
    while env.agents:
        actions = {a: per_agent(observations[a]) for a in env.agents}
        together = stacked(np.stack([observations[a] for a in env.agents]))
        # one robot at a time draws the same stream as all robots at once
        np.testing.assert_array_equal(np.stack(list(actions.values())), together)
        assert all(a.shape == (2,) and a.dtype == np.float32 for a in actions.values())
        observations, _, terms, truncs, _ = env.step(actions)
        steps += 1
        assert all(np.isfinite(o).all() for o in observations.values())
        pos = env.poses[:, :2]
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(N) * 9
        assert d.min() >= 2 * env.config.robot_radius - 1e-4
        inner = env.scenario.free_space.buffer(-(env.config.robot_radius - 1e-3))
        assert shapely.contains_xy(inner, pos[:, 0], pos[:, 1]).all()
    assert steps <= 30 and (all(truncs.values()) or all(terms.values()))


# --- one implementation for every input kind -----------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_numpy_and_torch_inputs_give_the_same_actions(name):
    flock = core(lookahead=lookahead_for(name))
    obs = flock.reset(seed=11)  # (B, n, D) torch float32
    from_torch = make_policy(name, flock.config, seed=4)(obs)
    from_numpy = make_policy(name, flock.config, seed=4)(obs.numpy())
    assert isinstance(from_numpy, np.ndarray) and from_numpy.dtype == np.float32
    np.testing.assert_array_equal(from_torch.numpy(), from_numpy)
    # a single robot (D,) gets what it gets inside the batch (deterministic controllers)
    if name not in ("random", "vicsek"):
        single = make_policy(name, flock.config)(obs[1, 4].numpy())
        np.testing.assert_array_equal(single, from_numpy[1, 4])


def test_float64_torch_input_keeps_dtype_and_matches_float32():
    obs = core().reset(seed=2)
    a32 = boids(obs, SENSING)
    a64 = boids(obs.double(), SENSING)
    assert a64.dtype == torch.float64
    torch.testing.assert_close(a64.float(), a32, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ["random", "vicsek"])
def test_seeded_stochastic_policies_are_deterministic(name):
    obs = core().reset(seed=0)
    a = [make_policy(name, SENSING, seed=7)(obs) for _ in range(2)]
    b = make_policy(name, SENSING, seed=8)(obs)
    torch.testing.assert_close(a[0], a[1], rtol=0, atol=0)
    assert not torch.equal(a[0], b)
    p = make_policy(name, SENSING, seed=7)
    assert not torch.equal(p(obs), p(obs)), "the stream must advance between calls"


def test_vicsek_takes_numpy_generators_and_needs_one_for_noise():
    obs = scan()
    x = vicsek(obs, SENSING, generator=np.random.default_rng(0))
    y = vicsek(obs, SENSING, generator=np.random.default_rng(0))
    np.testing.assert_array_equal(x, y)
    with pytest.raises(TypeError, match="seeded"):
        vicsek(obs, SENSING)
    quiet = vicsek(obs, SENSING, VicsekParams(noise=0.0))  # no generator needed without noise
    np.testing.assert_allclose(quiet, [1.0, 0.0], atol=1e-6)


# --- what the controllers do with what they see --------------------------------------------
def test_boids_separation_pushes_away_from_a_close_return():
    only_sep = BoidsParams(cohesion_weight=0, alignment_weight=0, path_weight=0)
    ahead = boids(scan({0: 0.15}), SENSING, only_sep)  # something 15 cm in front
    assert ahead[0] < -0.1 and abs(ahead[1]) < 1e-6
    left = boids(scan({9: 0.15}), SENSING, only_sep)  # beam 9 of 36 = 90 deg, the left
    assert left[1] < -0.1 and abs(left[0]) < 1e-6
    # with the default weights the forward drive along the path is cut by the obstacle ahead
    free, blocked = boids(scan(), SENSING), boids(scan({0: 0.12, 1: 0.14, 35: 0.14}), SENSING)
    assert blocked[0] < free[0]
    assert boids(scan({0: 1.0}), SENSING, only_sep)[0] == 0  # beyond the radius: no push


def test_perception_tells_a_robot_from_a_wall():
    # a robot 1 m away on the left: one short beam with free space on both sides
    r = torch.from_numpy(scan({9: 1.0})[LAYOUT.lidar] * SENSING.range_max)[None]
    mask = perception.neighbour_mask(r, SENSING, jump=0.2)
    assert mask[0].nonzero().flatten().tolist() == [9]
    centroid, count = perception.neighbour_centroid(r, SENSING, radius=1.5, jump=0.2)
    assert count.item() == 1
    torch.testing.assert_close(centroid[0], torch.tensor([0.0, 1.105]), atol=1e-5, rtol=0)
    # a wall 0.8 m to the left: ranges 0.8 / cos(offset) over a run of beams -> no neighbour
    wall = {9 + k: 0.8 / math.cos(math.radians(10 * k)) for k in range(-7, 8)}
    r = torch.from_numpy(scan(wall)[LAYOUT.lidar] * SENSING.range_max)[None]
    assert not perception.neighbour_mask(r, SENSING, jump=0.2).any()
    # a close robot covers several beams; it is still one neighbour
    close = {8: 0.17, 9: 0.12, 10: 0.17}
    r = torch.from_numpy(scan(close)[LAYOUT.lidar] * SENSING.range_max)[None]
    assert perception.neighbour_mask(r, SENSING, jump=0.2).sum() == 1


def test_boids_cohesion_and_alignment_terms():
    only_coh = BoidsParams(separation_weight=0, alignment_weight=0, path_weight=0)
    toward = boids(scan({9: 1.0}), SENSING, only_coh)
    assert toward[1] > 0.3 and abs(toward[0]) < 1e-6
    assert not boids(scan({9: 2.0}), SENSING, only_coh).any()  # outside cohesion_radius
    only_align = BoidsParams(separation_weight=0, cohesion_weight=0, path_weight=0)
    e = 0.5  # heading 0.5 rad left of the path: the path lies to the right, (cos e, -sin e)
    assert not boids(scan(heading_error=e), SENSING, only_align).any()  # alone: no consensus
    grouped = boids(scan({9: 1.0, 27: 1.0}, heading_error=e), SENSING, only_align)
    expected = 2 / 3 * 0.5 * np.array([math.cos(e), -math.sin(e)])
    np.testing.assert_allclose(grouped, expected, atol=1e-5)


def test_path_weight_alone_is_the_path_follower():
    obs = core().reset(seed=9)
    only_path = BoidsParams(separation_weight=0, cohesion_weight=0, alignment_weight=0)
    torch.testing.assert_close(boids(obs, LAYOUT, only_path), path_follower(obs, LAYOUT))


# --- construction ---------------------------------------------------------------------------
def test_make_policy_checks_names_and_parameters():
    with pytest.raises(ValueError, match="unknown scripted policy"):
        make_policy("nope")
    with pytest.raises(TypeError):
        make_policy("boids", cohesion_wieght=1.0)
    with pytest.raises(TypeError, match="takes no parameter"):
        make_policy("zero", gain=2.0)
    with pytest.raises(ValueError, match=">= 0"):
        BoidsParams(separation_weight=-1)
    with pytest.raises(TypeError):
        policy_factory("vicsek", speeed=1.0)  # caught when the factory is made
    p = make_policy("boids", FlockConfig(lidar_beams=24), cohesion_weight=0.9)
    assert p.params["cohesion_weight"] == 0.9
    assert p(np.zeros((3, 28), np.float32)).shape == (3, 2)
    with pytest.raises(ValueError, match="lidar_beams"):
        p(np.zeros((3, 40), np.float32))


def test_policies_dict_keeps_the_obs_layout_signature():
    obs = core().reset(seed=1)
    layout = ObservationLayout(36)
    for name, fn in POLICIES.items():
        action = fn(obs, layout)
        assert action.shape == (*obs.shape[:-1], 2), name
    torch.testing.assert_close(
        POLICIES["path"](obs, layout),
        torch.cat((obs[..., -1:], -obs[..., -2:-1]), -1).clamp(-1, 1),
    )
    assert not POLICIES["zero"](obs, layout).any()


def test_tuned_boids_is_boids_with_the_tuned_setting():
    import dataclasses

    import torch

    from flockzoo.baselines import TUNED_BOIDS, make_policy

    obs = torch.rand(2, 9, 40)
    tuned = make_policy("tuned_boids")
    by_hand = make_policy("boids", **dataclasses.asdict(TUNED_BOIDS))
    assert torch.equal(tuned(obs), by_hand(obs))
    assert make_policy("tuned_boids", path_weight=1.0).params["path_weight"] == 1.0


def test_lookahead_boids_need_the_lookahead_and_are_the_tuned_boids_half_steered_by_it():
    import dataclasses

    from flockzoo.baselines import LOOKAHEAD_BOIDS, TUNED_BOIDS

    assert LOOKAHEAD_BOIDS == dataclasses.replace(TUNED_BOIDS, lookahead_weight=0.5)
    flock = core("corridor", lookahead=4.0)
    obs = flock.reset(seed=1)
    ahead = make_policy("lookahead_boids", flock.config)
    assert torch.equal(ahead(obs), boids(obs, flock.config, LOOKAHEAD_BOIDS))
    with pytest.raises(ValueError, match="path_lookahead"):
        make_policy("lookahead_boids", core().config)(core().reset(seed=1))
