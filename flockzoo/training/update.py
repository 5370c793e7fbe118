"""The DDPG update: one gradient step of the critic and the actor, then the target networks.

[`Learner`][flockzoo.training.update.Learner] holds what the update changes: the actor, the
critic and their target copies, one Adam optimizer for each network and the count of updates
made. Its [`update`][flockzoo.training.update.Learner.update] is the whole algorithm step, the
counterpart of the `update(sampled_tensordict)` function of TorchRL's
`sota-implementations/ddpg/ddpg.py`; the loop ([`flockzoo.training.loop`][flockzoo.training.loop])
only decides which replay buffer each sample comes from and when.

The losses are TorchRL's `DDPGLoss` ones (TD(0) target, L2 critic loss, minus the critic's
value for the actor), computed by [`DirectDDPG`][flockzoo.training.update.DirectDDPG], which
calls the four networks on the sample's tensors; the targets move as `SoftUpdate` moves them,
in one foreach call. Why not `DDPGLoss.forward` and `SoftUpdate.step` themselves: they swap
parameters into the modules, and select, copy and look up tensordicts, on every update, time
the same arithmetic in plain torch does not spend (docs/performance.md: the whole `flockzoo train`
process is to cost at most 1.1x a plain PyTorch loop, `benchmarks/bench_train.py --whole`).
The `DDPGLoss` and `SoftUpdate` objects are still built
(`flockzoo.training.builders.make_loss`) and keep what they held: the loss owns
the target parameters (the target networks here are bound to those tensors, so the Polyak
step and checkpoint loads change them in place), gamma, the reward and done keys and the
checkpoint layout (`loss`), so checkpoints written before load and resume unchanged; the
updater holds the Polyak rate. `tests/training/test_update.py` checks that the losses,
gradients and updated weights equal those of `DDPGLoss` and `SoftUpdate` for every actor and
critic.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModule
    from torchrl.objectives import DDPGLoss, SoftUpdate
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.training import builders
from flockzoo.training.config import TrainConfig
from flockzoo.training.nstep import discount_key

Key = tuple[str, ...]
"""A (nested) tensordict key as a tuple of names."""


def _key(key: str | Sequence[str]) -> Key:
    return (key,) if isinstance(key, str) else tuple(key)


def _single(keys: Sequence[str | Sequence[str]], what: str) -> Key:
    if len(keys) != 1:
        raise ValueError(f"the {what} must write one entry, got out_keys {list(keys)}")
    return _key(keys[0])


def _bound_copy(module: TensorDictModule, params: TensorDictBase) -> nn.Module:
    """A copy of `module`'s network whose weights *are* the tensors of `params` (the loss's
    target parameters, same objects), so in-place updates of either are seen by both."""
    target = copy.deepcopy(module)
    params.to_module(target, return_swap=False, preserve_module_state=False)
    net = target.module
    assert isinstance(net, nn.Module)
    return net


def _polyak_pairs(loss: DDPGLoss) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """The online tensors that take gradients and their target tensors, in matching order:
    the pairs `SoftUpdate` moves (it leaves out what needs no gradient, such as buffers)."""
    sources: list[torch.Tensor] = []
    targets: list[torch.Tensor] = []
    for name in ("actor_network", "value_network"):
        online = getattr(loss, f"{name}_params")
        target = getattr(loss, f"target_{name}_params")
        for key, tensor in online.items(True, True):
            if tensor.requires_grad:
                sources.append(tensor)
                targets.append(target.get(key))
    return sources, targets


@contextmanager
def _frozen(params: Sequence[nn.Parameter]) -> Iterator[None]:
    """`params` take no gradient inside the block (as `DDPGLoss` detaches the critic's
    parameters for the actor's loss), and their `requires_grad` flags are restored after."""
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(params, flags, strict=True):
            p.requires_grad_(flag)


class Losses(NamedTuple):
    """The two DDPG losses of one sample (in the graph) and the critic's estimates."""

    value: torch.Tensor
    """The critic's TD(0) L2 loss."""
    actor: torch.Tensor
    """The actor's loss; in the graph only when asked for with `train_actor`."""
    pred_value: torch.Tensor
    """The critic's Q of the sampled actions, detached."""


class DirectDDPG:
    """`DDPGLoss`'s losses computed on its networks directly, without its `forward`.

    For a sample with `s` the actor's and critic's other inputs, `a` the stored action, `r`
    and `terminated` the entries under `"next"` that `loss.tensor_keys` names (the root ones
    for the team critic, the `("robot", ...)` ones, one per robot, for the per-robot
    critics; see `flockzoo.training.builders.make_loss`):

    - critic: `mean((Q(s, a) - y)^2)`, `y = r + gamma * (1 - terminated) * Q'(s', mu'(s'))`
      with the target networks `Q'`, `mu'` and no gradient through `y` (TorchRL's TD(0)
      estimate and its `"l2"` distance, `F.mse_loss`, no factor 1/2);
    - actor: `-mean(Q(s, mu(s)))`, with the critic's parameters taking no gradient from it.

    Each Q is squeezed in its last dim, so the means run over the batch (team critic) or
    the batch and the robots (per-robot critics), as in `DDPGLoss`. The critic's `done`
    key plays no part: TD(0) reads `terminated`, the transitions always carry it.
    """

    def __init__(self, loss: DDPGLoss) -> None:
        actor, critic = loss.actor_network, loss.value_network
        self.loss = loss
        self.actor: nn.Module = actor.module
        self.critic: nn.Module = critic.module
        self.actor_target = _bound_copy(actor, loss.target_actor_network_params)
        self.critic_target = _bound_copy(critic, loss.target_value_network_params)
        self.critic_params = list(self.critic.parameters())
        self.actor_in = tuple(_key(k) for k in actor.in_keys)
        self.action = _single(actor.out_keys, "actor")
        self.critic_in = tuple(_key(k) for k in critic.in_keys)
        if _single(critic.out_keys, "critic") != _key(loss.tensor_keys.state_action_value):
            raise ValueError("the critic does not write the loss's state-action value key")
        if self.action not in self.critic_in:
            raise ValueError("the critic does not read the actor's action")
        keys = loss.tensor_keys
        self.reward = ("next", *_key(keys.reward))
        self.terminated = ("next", *_key(keys.terminated))
        self.discount = discount_key(self.reward)  # n-step transitions only
        self._sources, self._targets = _polyak_pairs(loss)

    def move_targets(self, weight: float) -> None:
        """Polyak-average the targets towards the online networks: `target.lerp_(online,
        weight)` for every trained tensor, what `SoftUpdate.step` does with `weight = 1 - eps`,
        but in one foreach call on the same tensors (the updater walks tensordicts, a few
        tenths of a millisecond of every update)."""
        with torch.no_grad():
            torch._foreach_lerp_(self._targets, self._sources, weight)

    def _critic_inputs(
        self, sample: TensorDictBase, root: Key, action: torch.Tensor
    ) -> list[torch.Tensor]:
        """The critic's inputs under `root` (`()` now, `("next",)` next), with `action`."""
        return [
            action if key == self.action else sample.get((*root, *key)) for key in self.critic_in
        ]

    def _q(
        self, critic: nn.Module, sample: TensorDictBase, root: Key, action: torch.Tensor
    ) -> torch.Tensor:
        return critic(*self._critic_inputs(sample, root, action))

    def target(self, sample: TensorDictBase) -> torch.Tensor:
        """The TD(0) target `y`, without a graph (the order of TorchRL's
        `td0_return_estimate`, so that the floats agree)."""
        with torch.no_grad():
            next_action = self.actor_target(*(sample.get(("next", *k)) for k in self.actor_in))
            next_q = self._q(self.critic_target, sample, ("next",), next_action)
            not_terminated = (~sample.get(self.terminated)).int()
            # n-step transitions carry their own gamma^m; one-step ones take the loss's gamma
            # (a buffer: the checkpoint's value)
            gamma = sample.get(self.discount, None)
            if gamma is None:
                gamma = self.loss.value_estimator.gamma
            return sample.get(self.reward) + gamma * not_terminated * next_q

    def __call__(self, sample: TensorDictBase, train_actor: bool = True) -> Losses:
        """Both losses on `sample`; the actor's without a graph unless `train_actor`."""
        pred = self._q(self.critic, sample, (), sample.get(self.action)).squeeze(-1)
        target = self.target(sample).squeeze(-1)
        loss_value = F.mse_loss(pred, target, reduction="none").mean()
        with torch.set_grad_enabled(train_actor), _frozen(self.critic_params):
            action = self.actor(*(sample.get(k) for k in self.actor_in))
            loss_actor = (-self._q(self.critic, sample, (), action).squeeze(-1)).mean()
        return Losses(loss_value, loss_actor, pred.detach())


class UpdateStats(NamedTuple):
    """What one update reports, as floats (detached from the graph)."""

    q_value: float
    """Mean critic estimate over the sample, in the critic's (scaled reward) units."""
    critic_loss: float
    """The TD(0) L2 loss of the critic."""
    actor_loss: float
    """The actor's loss (minus the critic's value of its actions), also while the actor is
    still held back by `actor_warmup_updates`."""


@dataclass
class Learner:
    """The networks' training state: loss module, target updater, optimizers, update count.

    The actor, critic and optimizers are shared by every population of a run (a mixed run
    trains one actor on all of them), so a run has one learner. `loss` (TorchRL's
    `DDPGLoss`) owns the networks, their target parameters and the keys, and is what the
    checkpoint saves; `target_updater` gives the Polyak rate; the losses and the target step
    come from `direct` ([`DirectDDPG`][flockzoo.training.update.DirectDDPG], built from
    `loss`).
    """

    loss: DDPGLoss
    target_updater: SoftUpdate
    optim_actor: torch.optim.Adam
    optim_critic: torch.optim.Adam
    actor_warmup_updates: int = 0
    """Updates that train the critic alone before the actor starts to follow it."""
    updates: int = 0
    """Updates made so far in the run (saved in the checkpoint, so it counts across sessions)."""
    direct: DirectDDPG = field(init=False, repr=False)
    """The losses on the networks themselves, bound to `loss`'s target parameters."""

    def __post_init__(self) -> None:
        self.direct = DirectDDPG(self.loss)

    @classmethod
    def build(
        cls, config: TrainConfig, actor: TensorDictModule, critic: TensorDictModule
    ) -> Learner:
        """The loss over `actor` and `critic` and one Adam optimizer for each.

        The loss copies the actor into its target network, so any initial weights
        (`init_actor`) must be in `actor` before this is called.
        """
        loss, target_updater = builders.make_loss(config, actor, critic)
        return cls(
            loss=loss,
            target_updater=target_updater,
            # foreach: one call per step for all tensors instead of one per tensor; the same
            # numbers bit for bit on the CPU (checked), less optimizer time (docs/performance.md)
            optim_actor=torch.optim.Adam(
                loss.actor_network_params.values(True, True), lr=config.lr_actor, foreach=True
            ),
            optim_critic=torch.optim.Adam(
                loss.value_network_params.values(True, True), lr=config.lr_critic, foreach=True
            ),
            actor_warmup_updates=config.actor_warmup_updates,
        )

    def update(self, sample: TensorDictBase) -> UpdateStats:
        """One DDPG update on `sample` (a replay batch of team transitions).

        The critic always takes a step; the actor only after `actor_warmup_updates` updates
        (its loss is then added to the critic's, one backward pass for both: the two losses
        touch disjoint parameters, since the critic's loss uses the *target* actor and the
        actor's loss leaves the critic's parameters out of its graph). The targets then move
        by Polyak averaging.

        Returns:
            The sample's mean Q and the two losses, for the epoch's row.
        """
        train_actor = self.updates >= self.actor_warmup_updates
        losses = self.direct(sample, train_actor)
        self.optim_actor.zero_grad()
        self.optim_critic.zero_grad()
        total = losses.value + losses.actor if train_actor else losses.value
        total.backward()
        self.optim_critic.step()
        if train_actor:
            self.optim_actor.step()
        self.direct.move_targets(1.0 - self.target_updater.eps)
        self.updates += 1
        return UpdateStats(
            q_value=float(losses.pred_value.mean()),
            critic_loss=float(losses.value.detach()),
            actor_loss=float(losses.actor.detach()),
        )

    def state_dict(self) -> dict[str, dict]:
        """The loss's and optimizers' states under the checkpoint's keys (`loss`,
        `optim_actor`, `optim_critic`); the update count is saved beside them as `updates`."""
        return {
            "loss": self.loss.state_dict(),
            "optim_actor": self.optim_actor.state_dict(),
            "optim_critic": self.optim_critic.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Load what [`state_dict`][flockzoo.training.update.Learner.state_dict] saved, and
        `state["updates"]`.

        The loss loads in place (`nn.Module.load_state_dict` copies into its tensors), so the
        target networks of `direct` stay bound to the loaded target parameters.

        Raises:
            KeyError, TypeError, ValueError, RuntimeError: `state` lacks a key or does not fit
                these networks (the caller names the checkpoint).
        """
        self.loss.load_state_dict(state["loss"])
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        self.updates = state["updates"]
