"""The learner's update against a written-out plain torch DDPG update (critic step, actor step
through the updated critic, Polyak), for every actor and critic; its critic loss and TD
target against TorchRL's `DDPGLoss` on the same networks (the anchor)."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDictBase

from flockzoo.training import TrainConfig, builders
from flockzoo.training.update import Learner
from tests.training.anchor import ddpg_loss
from tests.training.tiny import TINY

# (actor, critic): every critic under the shared actor, the paper actor (reads "state") under
# the team and centralized critics, and the residual actor
CASES = [
    ("shared", "team"),
    ("shared", "grid"),
    ("shared", "decentralized"),
    ("shared", "centralized"),
    ("paper", "team"),
    ("paper", "centralized"),
    ("residual", "decentralized"),
    ("residual", "team"),
]


def _learner_and_sample(
    actor_kind: str, critic: str, **overrides
) -> tuple[Learner, TensorDictBase]:
    """A learner (DDPG unless `overrides` names the algorithm) with trained-looking (random,
    not initial) weights and targets that differ from them, and a replay sample in which some
    transitions end at the goal."""
    torch.manual_seed(0)
    options = {"per_agent_reward": True} if critic != "team" else {}
    config = TrainConfig(
        **{
            **TINY,
            "algorithm": "ddpg",
            "actor": actor_kind,
            "critic": critic,
            "env_options": options,
            **overrides,
        }
    )
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    critic_module = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    with torch.no_grad():  # the residual MLP starts at zero: give every weight a gradient path
        for p in [*actor.parameters(), *critic_module.parameters()]:
            p.add_(0.05 * torch.randn_like(p))
    critic2 = None
    if config.algorithm == "td3":
        critic2 = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    learner = Learner.build(config, actor, critic_module, critic2)
    with torch.no_grad():  # targets apart from the online networks
        for t in [*learner.actor_target.parameters(), *learner.critic_target.parameters()]:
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


def _nested(root: tuple, key: str | tuple) -> tuple:
    return (*root, *((key,) if isinstance(key, str) else key))


class Reference:
    """DDPG written out in plain torch on copies of a learner's four networks, in the order
    of TorchRL's sota DDPG and CleanRL: critic loss, critic step, actor loss through the
    updated critic, actor step, Polyak update of both targets."""

    def __init__(self, learner: Learner, config: TrainConfig) -> None:
        self.actor, self.critic = learner.actor, learner.critic  # for the keys only
        self.nets = {
            name: copy.deepcopy(getattr(learner, name).module)
            for name in ("actor", "critic", "actor_target", "critic_target")
        }
        self.optim_actor = torch.optim.Adam(self.nets["actor"].parameters(), lr=config.lr_actor)
        self.optim_critic = torch.optim.Adam(self.nets["critic"].parameters(), lr=config.lr_critic)
        self.gamma, self.tau = config.gamma, config.tau
        group = () if config.critic == "team" else ("robot",)
        self.reward, self.terminated = ("next", *group, "reward"), ("next", *group, "terminated")

    def act(self, net: str, sample: TensorDictBase, root: tuple) -> torch.Tensor:
        return self.nets[net](*(sample.get(_nested(root, k)) for k in self.actor.in_keys))

    def q(self, net: str, sample: TensorDictBase, root: tuple, action) -> torch.Tensor:
        inputs = [
            action if k == self.actor.out_keys[0] else sample.get(_nested(root, k))
            for k in self.critic.in_keys
        ]
        return self.nets[net](*inputs)

    def update(self, sample: TensorDictBase, train_actor: bool = True) -> tuple[float, ...]:
        with torch.no_grad():
            next_q = self.q(
                "critic_target", sample, ("next",), self.act("actor_target", sample, ("next",))
            )
            not_done = 1 - sample.get(self.terminated).int()
            y = sample.get(self.reward) + self.gamma * not_done * next_q
        q = self.q("critic", sample, (), sample.get(self.actor.out_keys[0]))
        critic_loss = ((q - y) ** 2).mean()
        self.optim_critic.zero_grad()
        critic_loss.backward()
        self.optim_critic.step()
        actor_loss = -self.q("critic", sample, (), self.act("actor", sample, ())).mean()
        if train_actor:
            self.optim_actor.zero_grad()
            actor_loss.backward()
            self.optim_actor.step()
        with torch.no_grad():
            for online, target in (("actor", "actor_target"), ("critic", "critic_target")):
                for p, t in zip(
                    self.nets[online].parameters(), self.nets[target].parameters(), strict=True
                ):
                    t.mul_(1 - self.tau).add_(self.tau * p)
        return q.mean().item(), critic_loss.item(), actor_loss.item()


def _close(a: torch.Tensor, b: torch.Tensor) -> None:
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def _config(actor_kind: str, critic: str) -> TrainConfig:
    """The DDPG config of the written-out DDPG reference."""
    return TrainConfig(**{**TINY, "algorithm": "ddpg", "actor": actor_kind, "critic": critic})


@pytest.mark.parametrize(("actor_kind", "critic"), CASES)
def test_updates_give_the_weights_of_the_written_out_ddpg_update(actor_kind, critic):
    learner, sample = _learner_and_sample(actor_kind, critic)
    reference = Reference(learner, _config(actor_kind, critic))
    assert sample.get(builders.terminated_key(critic)).any()  # the bootstrap mask is exercised
    for _ in range(3):  # later steps see Adam's moments and moved targets
        stats = learner.update(sample.clone())
        expected = reference.update(sample.clone())
        assert stats == pytest.approx(expected, rel=1e-5, abs=1e-6)
    for name, net in reference.nets.items():
        got = dict(getattr(learner, name).module.named_parameters())
        for key, tensor in net.named_parameters():
            _close(got[key], tensor)
    assert learner.updates == 3


def test_the_actor_loss_reads_the_updated_critic():
    """Not the pre-step critic (which a shared backward pass of both losses would use)."""
    learner, sample = _learner_and_sample("shared", "centralized")
    with torch.no_grad():
        pre_step = learner.actor_loss(sample)
    stats = learner.update(sample.clone())
    fresh, _ = _learner_and_sample("shared", "centralized")
    learner.actor.load_state_dict(fresh.actor.state_dict())  # back to the pre-step actor
    with torch.no_grad():
        post_step = learner.actor_loss(sample)  # the pre-step actor, the updated critic
    assert stats.actor_loss == float(post_step) != float(pre_step)


def test_warmup_updates_train_the_critic_alone_and_still_move_both_targets():
    learner, sample = _learner_and_sample("shared", "centralized", actor_warmup_updates=2)
    reference = Reference(learner, _config("shared", "centralized"))
    actor_before = copy.deepcopy(learner.actor.state_dict())
    target_before = copy.deepcopy(learner.actor_target.state_dict())
    for step in range(3):
        stats = learner.update(sample.clone())
        expected = reference.update(sample.clone(), train_actor=step >= 2)
        assert stats == pytest.approx(expected, rel=1e-5, abs=1e-6)
        if step == 1:
            assert all(
                torch.equal(v, actor_before[k]) for k, v in learner.actor.state_dict().items()
            )
            moved = learner.actor_target.state_dict()
            assert not all(torch.equal(v, target_before[k]) for k, v in moved.items())
    assert not all(torch.equal(v, actor_before[k]) for k, v in learner.actor.state_dict().items())
    for name, net in reference.nets.items():
        got = dict(getattr(learner, name).module.named_parameters())
        for key, tensor in net.named_parameters():
            _close(got[key], tensor)


@pytest.mark.parametrize("critic", ["team", "centralized"])
def test_an_n_step_transition_bootstraps_with_its_own_discount(critic):
    learner, sample = _learner_and_sample("shared", critic)
    reference = Reference(learner, _config("shared", critic))
    reward = sample.get(learner.reward_key)
    discount = torch.rand_like(reward)
    with_discount = sample.clone()
    with_discount.set(learner.discount_key, discount)
    with torch.no_grad():
        next_q = reference.q(
            "critic_target", sample, ("next",), reference.act("actor_target", sample, ("next",))
        )
        not_done = 1 - sample.get(learner.terminated_key).int()
    _close(learner.td_target(with_discount), (reward + discount * not_done * next_q).squeeze(-1))
    _close(learner.td_target(sample), (reward + learner.gamma * not_done * next_q).squeeze(-1))


@pytest.mark.filterwarnings("ignore:No target network updater")  # the anchor takes no step
@pytest.mark.parametrize(("actor_kind", "critic"), CASES)
def test_critic_loss_and_td_target_equal_torchrl_ddpg_loss(actor_kind, critic):
    learner, sample = _learner_and_sample(actor_kind, critic)
    loss = ddpg_loss(
        learner.actor,
        learner.critic,
        learner.actor_target,
        learner.critic_target,
        critic,
        learner.gamma,
    )
    value_loss, metadata = loss.loss_value(sample.clone())
    critic_loss, pred = learner.critic_loss(sample)
    _close(critic_loss, value_loss)
    _close(learner.td_target(sample), metadata["target_value"])
    _close(pred, metadata["pred_value"])
    actor_loss, _ = loss.loss_actor(sample.clone())
    _close(learner.actor_loss(sample), actor_loss)


def test_load_state_dict_restores_every_network_in_place():
    learner, sample = _learner_and_sample("shared", "team")
    other, _ = _learner_and_sample("shared", "team")
    other.update(sample)
    actor_params = list(learner.actor.parameters())
    # a copy, as a checkpoint file gives: the optimizers load their moments without copying
    learner.load_state_dict(copy.deepcopy({**other.state_dict(), "updates": other.updates}))
    assert all(a is b for a, b in zip(actor_params, learner.actor.parameters(), strict=True))
    for name in ("actor", "critic", "actor_target", "critic_target"):
        mine, theirs = getattr(learner, name).state_dict(), getattr(other, name).state_dict()
        assert all(torch.equal(mine[k], theirs[k]) for k in theirs)
    a, b = learner.update(sample.clone()), other.update(sample.clone())
    assert a == b


class TD3Reference(Reference):
    """TD3 written out on copies of a TD3 learner's six networks: both critics regress on one
    target, the smaller target critic's value of the smoothed target action; the actor (through
    the first critic) and the Polyak update of all targets on every second step."""

    def __init__(self, learner: Learner, config: TrainConfig) -> None:
        super().__init__(learner, config)
        for name in ("critic2", "critic2_target"):
            self.nets[name] = copy.deepcopy(getattr(learner, name).module)
        both = [*self.nets["critic"].parameters(), *self.nets["critic2"].parameters()]
        self.optim_critic = torch.optim.Adam(both, lr=config.lr_critic)
        self.steps = 0

    def update(self, sample: TensorDictBase, train_actor: bool = True) -> tuple[float, ...]:
        with torch.no_grad():
            next_action = self.act("actor_target", sample, ("next",))
            noise = (torch.randn_like(next_action) * 0.2).clamp(-0.5, 0.5)
            next_action = (next_action + noise).clamp(-1, 1)
            next_q = torch.minimum(
                self.q("critic_target", sample, ("next",), next_action),
                self.q("critic2_target", sample, ("next",), next_action),
            )
            not_done = 1 - sample.get(self.terminated).int()
            y = sample.get(self.reward) + self.gamma * not_done * next_q
        action = sample.get(self.actor.out_keys[0])
        q = self.q("critic", sample, (), action)
        critic_loss = ((q - y) ** 2).mean() + (
            (self.q("critic2", sample, (), action) - y) ** 2
        ).mean()
        self.optim_critic.zero_grad()
        critic_loss.backward()
        self.optim_critic.step()
        actor_loss = torch.tensor(math.nan)  # the delayed step computes no actor loss
        if self.steps % 2 == 0:
            actor_loss = -self.q("critic", sample, (), self.act("actor", sample, ())).mean()
            self.optim_actor.zero_grad()
            actor_loss.backward()
            self.optim_actor.step()
            with torch.no_grad():
                for online in ("actor", "critic", "critic2"):
                    for p, t in zip(
                        self.nets[online].parameters(),
                        self.nets[f"{online}_target"].parameters(),
                        strict=True,
                    ):
                        t.mul_(1 - self.tau).add_(self.tau * p)
        self.steps += 1
        return q.mean().item(), critic_loss.item(), actor_loss.item()


@pytest.mark.parametrize(("actor_kind", "critic"), [("shared", "centralized"), ("paper", "team")])
def test_td3_updates_give_the_weights_of_the_written_out_td3_update(actor_kind, critic):
    learner, sample = _learner_and_sample(actor_kind, critic, algorithm="td3")
    config = TrainConfig(**{**TINY, "actor": actor_kind, "critic": critic, "algorithm": "td3"})
    with torch.no_grad():  # the second critic apart from the first (they are built apart)
        assert learner.critic2 is not None and learner.critic2_target is not None
        for p in learner.critic2.parameters():
            p.add_(0.05 * torch.randn_like(p))
    reference = TD3Reference(learner, config)
    frozen_actor = [p.clone() for p in learner.actor.parameters()]
    for step in range(4):  # steps 1 and 3 move neither the actor nor the targets
        torch.manual_seed(100 + step)  # the same target noise on both sides
        stats = learner.update(sample.clone())
        torch.manual_seed(100 + step)
        expected = reference.update(sample.clone())
        assert stats == pytest.approx(expected, rel=1e-5, abs=1e-6, nan_ok=True)
        if step == 0:
            moved = [
                not torch.equal(a, b)
                for a, b in zip(frozen_actor, learner.actor.parameters(), strict=True)
            ]
            assert any(moved)
    for name, net in reference.nets.items():
        got = dict(getattr(learner, name).module.named_parameters())
        for key, tensor in net.named_parameters():
            _close(got[key], tensor)


def test_td3_takes_two_critics_and_ddpg_one():
    learner, _ = _learner_and_sample("shared", "decentralized")
    config = TrainConfig(**{**TINY, "critic": "decentralized", "algorithm": "td3"})
    with pytest.raises(ValueError, match="two critics"):
        Learner.build(config, learner.actor, learner.critic)
    with pytest.raises(ValueError, match="one critic"):
        Learner.build(
            _config("shared", "decentralized"), learner.actor, learner.critic, learner.critic
        )
    with pytest.raises(ValueError, match="algorithm must be one of 'td3', 'ddpg'"):
        TrainConfig(**{**TINY, "algorithm": "sac"})
