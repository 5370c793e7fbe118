"""Actors and critic: paper parameter counts, shapes over leading batch dims, bounds,
parameter sharing, action dependence, TensorDict keys and gradient flow."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from flockzoo.models import (
    ACTION_KEY,
    OBS_KEY,
    PAPER_CRITIC_PARAMETERS,
    STATE_KEY,
    VALUE_KEY,
    CentralCritic,
    PaperActor,
    SharedActorNet,
    count_parameters,
    make_critic,
    make_paper_actor,
    make_shared_actor,
    scatter_actions,
)
from flockzoo.task import grid_size

D = 40  # default obs_dim = lidar_beams + 4
LEADS = [(), (4,), (3, 5)]
POPULATIONS = [9, 100]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _state(lead: tuple[int, ...], n: int, channels: int = 3) -> torch.Tensor:
    k = grid_size(n)
    return torch.rand(*lead, k, k, channels) * 2 - 1


def _action(lead: tuple[int, ...], n: int) -> torch.Tensor:
    return torch.rand(*lead, n, 2) * 2 - 1


# ---------------------------------------------------------------- parameter counts


def test_paper_actor_has_the_papers_227270_parameters():
    actor = PaperActor(100)
    assert count_parameters(actor) == 227_270
    per_layer = [p.numel() for p in actor.parameters()]
    # conv1 3*25*20+20, conv2 20*25*50+50, dense 200*500+500, output 500*200+200
    assert sum(per_layer[0:2]) == 1_520
    assert sum(per_layer[2:4]) == 25_050
    assert sum(per_layer[4:6]) == 100_500
    assert sum(per_layer[6:8]) == 100_200
    assert actor.trunk.out_features == 2 * 2 * 50


def test_critic_count_is_the_documented_one():
    critic = CentralCritic(100)
    assert count_parameters(critic) == 128_571 == 2_520 + 25_050 + 100_500 + 501
    assert "128,571" in CentralCritic.__doc__
    assert f"{PAPER_CRITIC_PARAMETERS:,}" in CentralCritic.__doc__
    # The stack without conv1 already exceeds the paper's critic count (the docstring's claim).
    assert 25_050 + 100_500 + 501 > PAPER_CRITIC_PARAMETERS


def test_count_parameters_trainable_only():
    net = SharedActorNet(D, hidden=(8,))
    total = count_parameters(net)
    assert total == (D * 8 + 8) + (8 * 2 + 2)
    net.mlp[0].weight.requires_grad_(False)
    assert count_parameters(net, trainable_only=True) == total - D * 8
    assert count_parameters(net) == total


# ---------------------------------------------------------------- shapes and bounds


@pytest.mark.parametrize("n", POPULATIONS)
@pytest.mark.parametrize("lead", LEADS)
def test_output_shapes_and_bounds(n, lead):
    shared = SharedActorNet(D, hidden=(32, 32))
    paper = PaperActor(n)
    critic = CentralCritic(n)
    obs = torch.randn(*lead, n, D) * 50  # large inputs saturate the output squashers
    state = _state(lead, n) * 50

    a_shared = shared(obs)
    a_paper = paper(state)
    q = critic(state, a_paper)

    assert a_shared.shape == (*lead, n, 2)
    assert a_paper.shape == (*lead, n, 2)
    assert q.shape == (*lead, 1)
    for a in (a_shared, a_paper):
        assert a.dtype == torch.float32
        assert torch.all(a.abs() <= 1.0)
    assert torch.isfinite(q).all()


@pytest.mark.parametrize("n", [1, 4, 16, 25])
def test_small_and_odd_grids_work(n):
    """k < 4 is padded to 4 x 4; k = 5 pools 5 -> 2 -> 1."""
    state = _state((2,), n)
    assert PaperActor(n)(state).shape == (2, n, 2)
    assert CentralCritic(n)(state, _action((2,), n)).shape == (2, 1)


def test_critic_accepts_non_square_n_and_occupancy_channel():
    n = 10  # k = 4, six empty cells
    critic = CentralCritic(n, state_channels=4)
    assert critic.trunk.in_channels == 6
    assert critic(_state((3,), n, channels=4), _action((3,), n)).shape == (3, 1)
    assert PaperActor(9, in_channels=4)(_state((3,), 9, channels=4)).shape == (3, 9, 2)


def test_critic_broadcasts_leading_dims():
    critic = CentralCritic(9)
    state, action = _state((1,), 9), _action((5,), 9)
    q = critic(state, action)
    assert q.shape == (5, 1)
    torch.testing.assert_close(q[2], critic(state[0], action[2]))


def test_paper_actor_maps_output_pairs_to_robots():
    """Robot i's action is 2 * sigmoid(outputs[2i, 2i + 1]) - 1."""
    n = 9
    actor = PaperActor(n)
    out = actor.head[2]
    logits = torch.linspace(-3, 3, 2 * n)
    with torch.no_grad():
        out.weight.zero_()
        out.bias.copy_(logits)
    action = actor(_state((), n))
    torch.testing.assert_close(action, (2 * torch.sigmoid(logits) - 1).reshape(n, 2))


def test_paper_actor_rejects_non_square_population():
    with pytest.raises(ValueError, match=r"square population n = k\^2, got n=10.*shared actor"):
        PaperActor(10)
    with pytest.raises(ValueError, match="square population"):
        make_paper_actor(10)


def test_bad_shapes_raise_clear_errors():
    with pytest.raises(ValueError, match=r"state must have shape \(\.\.\., 3, 3, 3\)"):
        PaperActor(9)(torch.zeros(2, 4, 4, 3))
    with pytest.raises(ValueError, match=r"action must have shape \(\.\.\., 9, 2\)"):
        CentralCritic(9)(_state((2,), 9), torch.zeros(2, 8, 2))
    with pytest.raises(ValueError, match="obs_dim=40"):
        SharedActorNet(D)(torch.zeros(3, 39))


# ---------------------------------------------------------------- structure


def test_shared_actor_shares_parameters_and_is_local():
    n = 9
    net = SharedActorNet(D, hidden=(32, 32))
    obs = torch.randn(4, n, D)
    obs[:, 3] = obs[:, 7]  # robots 3 and 7 see the same thing
    action = net(obs)
    torch.testing.assert_close(action[:, 3], action[:, 7])
    # One network for every robot: equal to applying it robot by robot.
    torch.testing.assert_close(action, torch.stack([net(obs[:, i]) for i in range(n)], dim=1))

    # Robot i's action depends only on robot i's observation.
    changed = obs.clone()
    changed[:, 5] += torch.randn(4, D)
    after = net(changed)
    others = [i for i in range(n) if i != 5]
    torch.testing.assert_close(after[:, others], action[:, others], rtol=0, atol=0)
    assert not torch.allclose(after[:, 5], action[:, 5])


def test_scatter_actions_layout():
    n, k = 10, 4
    action = torch.arange(n * 2, dtype=torch.float32).reshape(n, 2) + 1
    grid = scatter_actions(action.expand(3, n, 2), k)
    assert grid.shape == (3, k, k, 2)
    for i in range(n):
        torch.testing.assert_close(grid[:, i // k, i % k], action[i].expand(3, 2))
    assert torch.all(grid.reshape(3, k * k, 2)[:, n:] == 0)


@pytest.mark.parametrize("n", [9, 10])
def test_critic_depends_on_every_robots_action(n):
    critic = CentralCritic(n)
    state, action = _state((2,), n), _action((2,), n)
    q = critic(state, action)
    for i in range(n):
        changed = action.clone()
        changed[:, i] = -changed[:, i]
        assert not torch.allclose(critic(state, changed), q), f"Q ignores robot {i}'s action"


# ---------------------------------------------------------------- TensorDict modules


def test_tensordict_modules_keys_and_shapes():
    b, n = 3, 9
    k = grid_size(n)
    td = TensorDict(
        {
            "robot": TensorDict({"observation": torch.randn(b, n, D)}, batch_size=(b, n)),
            "state": _state((b,), n),
        },
        batch_size=(b,),
    )
    shared = make_shared_actor(D, n, hidden=(16,), device="cpu")
    paper = make_paper_actor(n, device="cpu")
    critic = make_critic(n, device="cpu")

    assert shared.in_keys == [OBS_KEY] == [("robot", "observation")]
    assert shared.out_keys == paper.out_keys == [ACTION_KEY] == [("robot", "action")]
    assert paper.in_keys == [STATE_KEY] == ["state"]
    assert critic.in_keys == ["state", ("robot", "action")]
    assert critic.out_keys == [VALUE_KEY] == ["state_action_value"]
    assert isinstance(shared.module, SharedActorNet)
    assert isinstance(paper.module, PaperActor)
    assert isinstance(critic.module, CentralCritic)
    assert critic.module.k == k

    for actor in (shared, paper):
        out = critic(actor(td.clone()))
        assert out["robot", "action"].shape == (b, n, 2)
        assert out["state_action_value"].shape == (b, 1)

    # A collector's (B, T) batch, and the (N,) batch a replay buffer samples from it.
    stacked = torch.stack([td, td.clone()], dim=1)
    assert critic(shared(stacked))["state_action_value"].shape == (b, 2, 1)
    flat = stacked.reshape(-1)
    assert critic(paper(flat))["state_action_value"].shape == (2 * b, 1)
    with pytest.raises(ValueError, match="n_agents"):
        make_shared_actor(D, 0)


# ---------------------------------------------------------------- gradients


def _assert_all_grads(module: torch.nn.Module) -> None:
    for name, p in module.named_parameters():
        assert p.grad is not None, f"no gradient for {name}"
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"zero gradient for {name}"


@pytest.mark.parametrize("n", POPULATIONS)
def test_gradients_reach_every_parameter(n):
    shared = SharedActorNet(D, hidden=(32, 32))
    shared(torch.randn(8, n, D)).pow(2).sum().backward()
    _assert_all_grads(shared)

    paper, critic = PaperActor(n), CentralCritic(n)
    state = _state((8,), n)
    action = paper(state)
    q = critic(state, action)
    # DDPG's actor loss is -Q(s, pi(s)): its gradient must pass through the critic's
    # action channels into the actor.
    (-q.mean()).backward()
    _assert_all_grads(paper)
    _assert_all_grads(critic)

    a = _action((8,), n).requires_grad_(True)
    critic(state, a).sum().backward()
    per_robot = a.grad.abs().sum(dim=(0, 2))
    assert torch.all(per_robot > 0), "dQ/da is zero for some robot"


@pytest.mark.parametrize("n", [9, 10, 100])
def test_per_robot_critic_gives_one_q_per_robot_that_sees_the_flock(n):
    from flockzoo.models import ROBOT_VALUE_KEY, PerRobotCritic, make_per_robot_critic

    torch.manual_seed(0)
    k = math.isqrt(n - 1) + 1
    critic = PerRobotCritic(n)
    state, action = torch.rand(3, k, k, 3), torch.rand(3, n, 2) * 2 - 1
    q = critic(state, action)
    assert q.shape == (3, n, 1)
    moved = action.clone()
    moved[:, 0] = -moved[:, 0]
    changed = (critic(state, moved) - q).abs().squeeze(-1)
    assert changed[:, 0].min() > 0  # robot 0's own Q depends on its action
    assert changed[:, -1].max() > 0  # and the flock context reaches the other robots
    module = make_per_robot_critic(n)
    assert module.out_keys == [ROBOT_VALUE_KEY]
