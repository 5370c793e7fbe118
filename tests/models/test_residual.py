"""The residual actor: the tuned boids plus a bounded learned correction
(flockzoo.nets.residual)."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch import nn

from flockzoo.baselines import TUNED_BOIDS, BoidsParams, Sensing, boids
from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.nets.residual import RESIDUAL_SCALE_MAX, ResidualBoidsNet
from flockzoo.training import TrainConfig, builders
from flockzoo.training.loop import train
from flockzoo.training.policy import as_policy, load_actor
from tests.training.tiny import tiny


def _observations(n: int = 9, batch: int = 2, steps: int = 40) -> torch.Tensor:
    """Real observations: a batched world driven by boids for a few steps (robots near walls,
    neighbours and each other, not random numbers)."""
    core = BatchedFlock(num_envs=batch, n_agents=n, scenario="corridor", max_cycles=10**6)
    obs = core.reset(seed=3)
    frames = [obs]
    for _ in range(steps):
        obs = core.step(boids(obs, core.config, TUNED_BOIDS)).obs
        frames.append(obs)
    return torch.cat(frames).to(torch.float32)


def test_an_untrained_residual_actor_is_the_tuned_boids():
    obs = _observations()
    net = ResidualBoidsNet(obs.shape[-1])
    assert torch.equal(net(obs), boids(obs, None, TUNED_BOIDS))


def test_the_correction_is_bounded_by_the_scale():
    obs = _observations()
    net = ResidualBoidsNet(obs.shape[-1], hidden=(16,), scale=0.3)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 3.0)  # a wildly trained residual
    out = net(obs)
    base = boids(obs, None, TUNED_BOIDS)
    assert out.abs().max() <= 1.0
    assert (out - base).abs().max() <= 0.3 + 1e-6
    assert (out - base).abs().max() > 0.1  # it does move the action


def test_gradients_reach_the_residual_only():
    obs = _observations(steps=2)
    net = ResidualBoidsNet(obs.shape[-1], hidden=(16,))
    net(obs).sum().backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None for g in grads)
    assert net.mlp[-2].weight.grad.abs().sum() > 0  # the zero-initialised output layer learns


def test_each_robot_acts_on_its_own_observation():
    obs = _observations(steps=1)[:1]
    net = ResidualBoidsNet(obs.shape[-1], hidden=(16,))
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 1.0)
    changed = obs.clone()
    changed[0, 4] = torch.rand_like(changed[0, 4])
    before, after = net(obs), net(changed)
    assert not torch.equal(before[0, 4], after[0, 4])
    keep = [i for i in range(obs.shape[1]) if i != 4]
    assert torch.equal(before[0, keep], after[0, keep])


def test_sizes_that_do_not_fit_are_refused():
    with pytest.raises(ValueError, match="obs_dim 39 does not fit a 36-beam"):
        ResidualBoidsNet(39)
    with pytest.raises(ValueError, match="residual scale"):
        ResidualBoidsNet(40, scale=0.0)
    with pytest.raises(ValueError, match="observation must end in obs_dim=40"):
        ResidualBoidsNet(40)(torch.zeros(3, 41))
    with pytest.raises(ValueError, match=r"actor option scale must be in \(0, 2\], got 3$"):
        TrainConfig(actor="residual", actor_options={"scale": 3})
    with pytest.raises(ValueError, match="actor must be one of"):
        TrainConfig(actor="boids")


def test_the_network_and_the_config_share_one_scale_bound():
    assert ResidualBoidsNet(40, hidden=(4,), scale=RESIDUAL_SCALE_MAX).scale == RESIDUAL_SCALE_MAX
    config = TrainConfig(actor="residual", actor_options={"scale": RESIDUAL_SCALE_MAX})
    assert config.actor_options["scale"] == 2
    above = RESIDUAL_SCALE_MAX + 1e-6
    with pytest.raises(ValueError, match=r"^residual scale must be in \(0, 2\], got"):
        ResidualBoidsNet(40, scale=above)
    with pytest.raises(ValueError, match=r"^actor option scale must be in \(0, 2\], got"):
        TrainConfig(actor="residual", actor_options={"scale": above})


def test_the_description_rebuilds_the_same_network():
    sensing = Sensing.from_config(FlockConfig(lidar_beams=24, lidar_range_max=2.0))
    base = dataclasses.replace(TUNED_BOIDS, path_weight=0.9)
    net = ResidualBoidsNet(28, (8, 8), 0.25, base, sensing)
    again = ResidualBoidsNet.from_description(net.describe())
    again.load_state_dict(net.state_dict())
    assert again.describe() == net.describe()
    assert again.base == base and again.sensing == sensing


def test_the_builder_reads_the_envs_sensor_facts():
    config = TrainConfig(
        actor="residual", agents=9, env_options={"lidar_beams": 24, "lidar_range_max": 2.5}
    )
    net = builders.make_actor(config, 28).module
    assert isinstance(net, ResidualBoidsNet)
    assert net.sensing.beams == 24 and net.sensing.range_max == 2.5
    assert net.base == TUNED_BOIDS and isinstance(net.base, BoidsParams)


def test_a_residual_run_trains_checkpoints_and_reloads(tmp_path):
    """Across population sizes (the actor is decentralized), then load_actor gives the very
    actions of the trained actor, and the export refuses it with a reason."""
    config = tiny(tmp_path, "res", actor="residual", agents_mix=(16,), actor_hidden=(32,))
    train(config)
    loaded_config, actor = load_actor(tmp_path / "res")
    assert loaded_config.actor == "residual"
    net = actor.module
    assert isinstance(net, ResidualBoidsNet)
    obs = _observations(steps=3)
    trained = net(obs)
    assert not torch.equal(trained, boids(obs, None, TUNED_BOIDS))  # it learned a correction
    state = torch.zeros(obs.shape[0], 3, 3, 3)
    assert torch.equal(as_policy(actor)(obs, state), trained)
    from flockzoo.export import export_actor

    with pytest.raises(TypeError, match="residual actor"):
        export_actor(actor, tmp_path / "res.pt2", obs.shape[-1])


def _scan(close_beam: int | None, distance: float = 0.15) -> torch.Tensor:
    """One robot's observation: nothing in range except, optionally, one close return."""
    layout = Sensing().layout
    obs = torch.zeros(layout.size)
    obs[layout.lidar] = 1.0
    if close_beam is not None:
        obs[layout.lidar.start + close_beam] = distance / Sensing().range_max
    obs[layout.heading_error_cos] = 1.0
    return obs


def test_the_safety_filter_blocks_corrections_toward_close_returns():
    net = ResidualBoidsNet(40, (8,), safety_radius=0.3)
    ahead = _scan(0)  # beam 0 points along the heading: something 0.15 m ahead
    forward, left = torch.tensor([0.4, 0.0]), torch.tensor([0.0, 0.4])
    back = torch.tensor([-0.4, 0.0])
    assert torch.allclose(net.filtered(ahead, forward), torch.zeros(2), atol=1e-6)
    assert torch.allclose(net.filtered(ahead, left), left)  # sideways is not toward it
    assert torch.equal(net.filtered(ahead, back), back)  # away from it is always allowed
    clear = _scan(None)
    assert torch.equal(net.filtered(clear, forward), forward)  # nothing near: no change
    far = _scan(0, distance=0.5)
    assert torch.equal(net.filtered(far, forward), forward)  # beyond the safety radius


def test_the_safety_filter_travels_with_the_description():
    net = ResidualBoidsNet(40, (8,), safety_radius=0.25)
    assert ResidualBoidsNet.from_description(net.describe()).safety_radius == 0.25
    with pytest.raises(ValueError, match="safety_radius"):
        ResidualBoidsNet(40, safety_radius=-1.0)
    with pytest.raises(ValueError, match="actor option safety_radius must be >= 0"):
        TrainConfig(actor="residual", actor_options={"safety_radius": -1.0})
    config = TrainConfig(actor="residual", agents=9, actor_options={"safety_radius": 0.3})
    built = builders.make_actor(config, 40).module
    assert isinstance(built, ResidualBoidsNet) and built.safety_radius == 0.3


def _with_correction(net: ResidualBoidsNet, correction: tuple[float, float]) -> ResidualBoidsNet:
    """`net` whose MLP outputs tanh^-1 of `correction / scale` for every input (bias only)."""
    last = net.mlp[-2]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.atanh(torch.tensor(correction) / net.scale))
    return net


def test_the_crowd_gate_hands_a_packed_robot_back_to_the_boids():
    net = _with_correction(ResidualBoidsNet(40, (8,), scale=0.3, crowd_radius=0.7), (-0.2, -0.1))
    floor = net.sensing.range_min
    touching, halfway, clear = _scan(9, floor), _scan(9, 0.5 * (floor + 0.7)), _scan(None)
    obs = torch.stack((touching, halfway, clear, _scan(9, 0.7)))
    gate = net.crowd_gate(obs)
    assert gate.shape == (4, 1)
    assert torch.allclose(gate[:, 0], torch.tensor([0.0, 0.5, 1.0, 1.0]), atol=1e-6)
    base = boids(obs, None, TUNED_BOIDS)
    action = net(obs)
    assert torch.equal(action[0], base[0])  # touching: the tuned boids alone
    assert torch.allclose(action[2], (base[2] + torch.tensor([-0.2, -0.1])).clamp(-1, 1))
    assert torch.allclose(action[1] - base[1], 0.5 * (action[2] - base[2]), atol=1e-6)


def test_without_the_gate_the_correction_is_the_same_everywhere():
    net = _with_correction(ResidualBoidsNet(40, (8,), scale=0.3), (-0.2, -0.1))
    obs = torch.stack((_scan(9, net.sensing.range_min), _scan(None)))
    assert torch.allclose(net(obs) - boids(obs, None, TUNED_BOIDS), torch.tensor([-0.2, -0.1]))


def test_the_gate_passes_gradient_to_the_correction_only_where_it_is_open():
    net = _with_correction(ResidualBoidsNet(40, (8,), scale=0.3, crowd_radius=0.7), (0.0, 0.0))
    obs = torch.stack((_scan(9, net.sensing.range_min), _scan(None)))
    net(obs).sum().backward()
    grad = net.mlp[-2].bias.grad
    assert grad is not None and torch.all(grad > 0)  # from the clear robot alone
    net.zero_grad()
    net(obs[:1]).sum().backward()
    assert torch.equal(net.mlp[-2].bias.grad, torch.zeros(2))  # the touching robot: none


def test_the_crowd_gate_travels_with_the_description_and_the_config():
    net = ResidualBoidsNet(40, (8,), crowd_radius=0.6)
    assert ResidualBoidsNet.from_description(net.describe()).crowd_radius == 0.6
    old = {k: v for k, v in net.describe().items() if k != "crowd_radius"}
    assert ResidualBoidsNet.from_description(old).crowd_radius == 0.0  # cards before the gate
    for bad in (-0.5, 0.05, Sensing().range_min, 10.0, float("nan")):
        with pytest.raises(ValueError, match="crowd_radius"):
            ResidualBoidsNet(40, crowd_radius=bad)
    with pytest.raises(ValueError, match="actor option crowd_radius must be >= 0"):
        TrainConfig(actor="residual", actor_options={"crowd_radius": -1.0})
    config = TrainConfig(actor="residual", agents=9, actor_options={"crowd_radius": 0.7})
    built = builders.make_actor(config, 40).module
    assert isinstance(built, ResidualBoidsNet) and built.crowd_radius == 0.7


def _mirrored(net: ResidualBoidsNet, obs: torch.Tensor) -> torch.Tensor:
    """The observation of the mirror-image world: the scan read clockwise (beam k is beam -k),
    turn rate and heading-error sine negated (docs/environment.md's layout)."""
    layout, beams = net.sensing.layout, net.sensing.beams
    out = obs.clone()
    out[..., layout.lidar] = obs[..., layout.lidar][..., [(-k) % beams for k in range(beams)]]
    out[..., layout.turn_rate] = -obs[..., layout.turn_rate]
    out[..., layout.heading_error_sin] = -obs[..., layout.heading_error_sin]
    return out


def test_a_mirror_residual_turns_right_in_the_mirror_world_as_it_turns_left_in_this_one():
    obs = _observations(steps=20)
    torch.manual_seed(0)
    net = ResidualBoidsNet(40, (16,), scale=0.5, safety_radius=0.3, crowd_radius=0.7, mirror=True)
    nn.init.normal_(net.mlp[-2].weight)  # a correction that is far from symmetric by itself
    flip = torch.tensor([1.0, -1.0])
    assert torch.allclose(net(_mirrored(net, obs)), net(obs) * flip, atol=1e-6)
    plain = ResidualBoidsNet(40, (16,), scale=0.5, mirror=False)
    plain.mlp.load_state_dict(net.mlp.state_dict())
    assert not torch.allclose(plain(_mirrored(net, obs)), plain(obs) * flip, atol=1e-3)
    base = boids(obs, None, TUNED_BOIDS)  # the base is symmetric by itself
    assert torch.allclose(boids(_mirrored(net, obs), None, TUNED_BOIDS), base * flip, atol=1e-6)


def test_an_untrained_mirror_residual_is_the_tuned_boids_and_the_flag_travels():
    obs = _observations(steps=3)
    net = ResidualBoidsNet(40, (8,), mirror=True)
    assert torch.equal(net(obs), boids(obs, None, TUNED_BOIDS))
    assert ResidualBoidsNet.from_description(net.describe()).mirror is True
    old = {k: v for k, v in net.describe().items() if k != "mirror"}
    assert ResidualBoidsNet.from_description(old).mirror is False  # cards before the option
    assert set(net.state_dict()) == set(ResidualBoidsNet(40, (8,)).state_dict())
    assert list(net.buffers()) == []  # TorchRL's target copies would take (and perturb) them
    config = TrainConfig(actor="residual", actor_options={"mirror": True})
    built = builders.make_actor(config, 40).module
    assert isinstance(built, ResidualBoidsNet) and built.mirror
