"""The lookahead path direction (FlockConfig.path_lookahead): values, layout, and the controllers
that read it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test
from torch import nn

import flockzoo
from flockzoo.baselines import TUNED_BOIDS, BoidsParams, Sensing, boids
from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.nets.residual import ResidualBoidsNet
from flockzoo.sim.path import PathGeometry
from flockzoo.task import ObservationLayout, lookahead_error
from flockzoo.training import TrainConfig, builders

L_PATH = PathGeometry(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]), "cpu", torch.float64)


def _error(pos, theta, distance):
    pos = torch.tensor([pos], dtype=torch.float64)
    angle, arc = L_PATH.project(pos)
    theta = torch.tensor([theta], dtype=torch.float64)
    return float(lookahead_error(L_PATH, pos, theta, angle, arc, distance)[0])


def test_the_lookahead_is_the_direction_of_the_path_ahead():
    # on the first leg, beside it or on it: the path 2 m ahead is still straight
    assert _error([1.0, 0.5], 0.0, 2.0) == pytest.approx(0.0)
    assert _error([1.0, -0.7], 0.2, 2.0) == pytest.approx(0.2)
    # 1 m before the corner with 2 m of lookahead: the chord to 1 m up the second leg
    assert _error([3.0, 0.0], 0.0, 2.0) == pytest.approx(-math.pi / 4)
    assert _error([3.0, 0.4], 0.0, 2.0) == pytest.approx(-math.pi / 4)  # beside: the same
    # a lookahead beyond the goal aims at the goal; at the goal itself, the path tangent
    assert _error([4.0, 1.0], 0.0, 50.0) == pytest.approx(-math.pi / 2)
    assert _error([4.0, 3.0], 0.3, 50.0) == pytest.approx(0.3 - math.pi / 2)


def test_the_layout_grows_by_two_values_only_with_the_option():
    plain, ahead = (
        ObservationLayout(36),
        ObservationLayout.from_config(FlockConfig(path_lookahead=3.0)),
    )
    assert (plain.size, ahead.size) == (40, 42)
    assert (ahead.lookahead_sin, ahead.lookahead_cos) == (slice(40, 41), slice(41, 42))
    with pytest.raises(ValueError, match="path_lookahead"):
        _ = plain.lookahead_sin
    for bad in (-1.0, float("nan"), "3"):
        with pytest.raises((TypeError, ValueError), match="path_lookahead"):
            FlockConfig(path_lookahead=bad)


def test_pettingzoo_api_with_the_lookahead():
    env = flockzoo.parallel_env(9, "corridor", max_cycles=60, path_lookahead=3.0)
    parallel_api_test(env, num_cycles=80)
    obs, _ = env.reset(seed=0)
    space = env.observation_space(env.agents[0])
    assert space.shape == (42,)
    assert all(space.contains(o) for o in obs.values())


def test_boids_read_the_lookahead_only_when_asked():
    config = FlockConfig(path_lookahead=3.0)
    core = BatchedFlock(2, 9, "corridor", seed=1, config=config)
    obs = core.reset()
    sensing = Sensing.from_config(config)
    plain = boids(obs[..., :40], Sensing(), TUNED_BOIDS)
    assert torch.equal(boids(obs, sensing, TUNED_BOIDS), plain)  # weight 0: values ignored
    ahead = BoidsParams(**{**dataclasses.asdict(TUNED_BOIDS), "lookahead_weight": 1.0})
    assert not torch.allclose(boids(obs, sensing, ahead), plain)
    with pytest.raises(ValueError, match="lookahead"):
        boids(obs[..., :40], Sensing(), ahead)
    with pytest.raises(ValueError, match="lookahead_weight"):
        BoidsParams(lookahead_weight=1.5)


def test_a_mirror_residual_with_the_lookahead_is_mirror_equivariant():
    config = FlockConfig(path_lookahead=3.0)
    core = BatchedFlock(2, 9, "corridor", seed=3, config=config, max_cycles=10**6)
    sensing = Sensing.from_config(config)
    frames = [core.reset()]
    for _ in range(20):
        frames.append(core.step(boids(frames[-1], sensing, TUNED_BOIDS)).obs)
    obs = torch.cat(frames)
    torch.manual_seed(0)
    net = ResidualBoidsNet(42, (16,), scale=0.5, sensing=sensing, mirror=True)
    nn.init.normal_(net.mlp[-2].weight)
    layout, beams = sensing.layout, sensing.beams
    mirrored = obs.clone()
    mirrored[..., layout.lidar] = obs[..., layout.lidar][..., [(-k) % beams for k in range(beams)]]
    for name in ("turn_rate", "heading_error_sin", "lookahead_sin"):
        mirrored[..., getattr(layout, name)] = -obs[..., getattr(layout, name)]
    flip = torch.tensor([1.0, -1.0])
    assert torch.allclose(net(mirrored), net(obs) * flip, atol=1e-6)
    again = ResidualBoidsNet.from_description(net.describe())
    assert again.sensing.lookahead and again.obs_dim == 42


def test_the_residual_base_can_steer_by_the_lookahead():
    with pytest.raises(ValueError, match="path_lookahead"):
        TrainConfig(actor="residual", actor_options={"lookahead_weight": 1.0})
    with pytest.raises(ValueError, match="actor option lookahead_weight"):
        TrainConfig(
            actor="residual",
            actor_options={"lookahead_weight": 2.0},
            env_options={"path_lookahead": 3.0},
        )
    config = TrainConfig(
        actor="residual",
        actor_options={"lookahead_weight": 0.5},
        env_options={"path_lookahead": 3.0},
    )
    net = builders.make_actor(config, 42).module
    assert isinstance(net, ResidualBoidsNet)
    assert net.base.lookahead_weight == 0.5 and net.sensing.lookahead
    assert ResidualBoidsNet.from_description(net.describe()).base.lookahead_weight == 0.5
