"""The learner's direct losses (`DirectDDPG`) against TorchRL's `DDPGLoss` and `SoftUpdate`
on the same sample and weights: the same losses, gradients and weights after full updates."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDictBase

from flockzoo.training import TrainConfig, builders
from flockzoo.training.update import Learner
from tests.training.tiny import TINY

# (actor, critic): every critic under the shared actor, the paper actor (reads "state") under
# the team critic, and the residual actor
CASES = [
    ("shared", "team"),
    ("shared", "grid"),
    ("shared", "decentralized"),
    ("shared", "centralized"),
    ("paper", "team"),
    ("residual", "decentralized"),
    ("residual", "team"),
]


def _learner_and_sample(actor_kind: str, critic: str) -> tuple[Learner, TensorDictBase]:
    """A learner with trained-looking (random, not initial) weights and targets that differ
    from them, and a replay sample in which some transitions end at the goal."""
    torch.manual_seed(0)
    options = {"per_agent_reward": True} if critic != "team" else {}
    config = TrainConfig(**{**TINY, "actor": actor_kind, "critic": critic, "env_options": options})
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    critic_module = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    with torch.no_grad():  # the residual MLP starts at zero: give every weight a gradient path
        for p in [*actor.parameters(), *critic_module.parameters()]:
            p.add_(0.05 * torch.randn_like(p))
    learner = Learner.build(config, actor, critic_module)
    with torch.no_grad():  # targets apart from the online networks
        for t in learner.loss.target_actor_network_params.values(True, True):
            t.add_(0.05 * torch.randn_like(t))
        for t in learner.loss.target_value_network_params.values(True, True):
            t.add_(0.05 * torch.randn_like(t))
        batch = env.rollout(40, actor, break_when_any_done=False)
    batch = builders.team_transitions(
        batch, config.reward_scale, config.reward_offset, critic, goal_value=1.5
    )[:32]
    ends = torch.zeros(32, dtype=torch.bool)
    ends[::5] = True  # no bootstrap from these (the env rarely ends in 40 steps)
    for key in [("next", "terminated"), ("next", "robot", "terminated")]:
        if key in batch.keys(True):
            flags = batch.get(key)
            batch.set(key, ends.view(-1, *([1] * (flags.dim() - 1))).expand_as(flags).clone())
    return learner, batch


def _grads(learner: Learner) -> list[torch.Tensor]:
    params = [*learner.direct.actor.parameters(), *learner.direct.critic.parameters()]
    return [p.grad.clone() if p.grad is not None else torch.zeros_like(p) for p in params]


def _close(a: torch.Tensor, b: torch.Tensor) -> None:
    torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(("actor_kind", "critic"), CASES)
def test_direct_losses_and_gradients_equal_ddpg_loss(actor_kind, critic):
    learner, sample = _learner_and_sample(actor_kind, critic)
    reference = learner.loss(sample.clone())
    direct = learner.direct(sample)
    _close(direct.value, reference["loss_value"])
    _close(direct.actor, reference["loss_actor"])
    _close(direct.pred_value, reference["pred_value"])
    assert sample.get(learner.direct.terminated).any()  # the bootstrap mask was exercised

    for total in [
        lambda out: out["loss_value"] + out["loss_actor"],  # both losses, as in update
        lambda out: out["loss_actor"],  # the actor's alone: no gradient on the critic
    ]:
        learner.optim_actor.zero_grad(set_to_none=False)
        learner.optim_critic.zero_grad(set_to_none=False)
        total(learner.loss(sample.clone())).backward()
        expected = _grads(learner)
        learner.optim_actor.zero_grad(set_to_none=False)
        learner.optim_critic.zero_grad(set_to_none=False)
        out = learner.direct(sample)
        total({"loss_value": out.value, "loss_actor": out.actor}).backward()
        got = _grads(learner)
        assert any(g.abs().sum() > 0 for g in got)
        for g, e in zip(got, expected, strict=True):
            _close(g, e)
    critic_grads = [p.grad for p in learner.direct.critic.parameters()]
    assert all(g is not None and not g.any() for g in critic_grads)  # after the actor's alone


def _torchrl_update(learner: Learner, sample: TensorDictBase) -> None:
    """The update as it was before `DirectDDPG`: `DDPGLoss.forward`, both steps, Polyak."""
    out = learner.loss(sample)
    learner.optim_actor.zero_grad()
    learner.optim_critic.zero_grad()
    (out["loss_value"] + out["loss_actor"]).backward()
    learner.optim_critic.step()
    learner.optim_actor.step()
    learner.target_updater.step()


@pytest.mark.parametrize(("actor_kind", "critic"), CASES)
def test_one_update_gives_the_weights_of_the_ddpg_loss_update(actor_kind, critic):
    learner, sample = _learner_and_sample(actor_kind, critic)
    reference, same = _learner_and_sample(actor_kind, critic)  # not a deepcopy: that unties
    assert (same == sample).all()  # the loss's parameters from its networks and optimizers
    for _ in range(2):  # the second step sees Adam's moments and moved targets
        _torchrl_update(reference, sample.clone())
        learner.update(sample.clone())
    got, expected = learner.loss.state_dict(), reference.loss.state_dict()
    assert got.keys() == expected.keys()
    for key in got:
        _close(got[key], expected[key])
    # the target networks the direct losses call are the loss's moved target parameters
    for name in _tensor_names(learner.loss.target_actor_network_params):
        bound = _tensor(learner.direct.actor_target, name)
        _close(bound, got[f"target_actor_network_params.module.{name}"])


def _tensor_names(params: TensorDictBase) -> list[str]:
    """The module paths (`mlp.0.weight`) of a loss's parameters (keys under "module")."""
    return [".".join(key[1:]) for key in params.keys(True, True)]


def _tensor(module: torch.nn.Module, name: str) -> torch.Tensor:
    for part in name.split("."):
        module = getattr(module, part)
    assert isinstance(module, torch.Tensor)
    return module


def test_load_state_dict_keeps_the_target_networks_bound():
    learner, sample = _learner_and_sample("shared", "team")
    other, _ = _learner_and_sample("shared", "team")
    other.update(sample)
    learner.load_state_dict({**other.state_dict(), "updates": other.updates})
    params = learner.loss.target_value_network_params
    for name in _tensor_names(params):
        bound = _tensor(learner.direct.critic_target, name)
        assert bound is params.get(("module", *name.split(".")))
        _close(bound, other.loss.target_value_network_params.get(("module", *name.split("."))))
    a, b = learner.update(sample.clone()), other.update(sample.clone())
    assert a == b
