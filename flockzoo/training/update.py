"""The DDPG update: a critic step, an actor step against the updated critic, the targets.

[`Learner`][flockzoo.training.update.Learner] holds what the update changes: the actor, the
critic, their target copies, one Adam optimizer for each network, gamma, the Polyak rate
and the count of updates made. Its [`update`][flockzoo.training.update.Learner.update] is
the whole algorithm step, the counterpart of the `update(sampled_tensordict)` function of
TorchRL's `sota-implementations/ddpg/ddpg.py` and of the update block of CleanRL's
`ddpg_continuous_action.py`, in their order: the critic's TD(0) loss and its step, then the
actor's loss through the *updated* critic and its step, then the Polyak update of both
targets. The loop ([`flockzoo.training.loop`][flockzoo.training.loop]) only decides which
replay buffer each sample comes from and when.

The losses are TorchRL's `DDPGLoss` ones (TD(0) target from the target networks, L2 critic
loss without a factor 1/2, minus the critic's value for the actor), written on the networks
themselves, and the targets move as `SoftUpdate` moves them, in one foreach lerp. Why not
`DDPGLoss` and `SoftUpdate`: they keep the networks' parameters in tensordicts and swap them
into the modules, and select, copy and look up tensordicts, on every call, work that the
same arithmetic on the networks does not need (the costs: docs/performance.md). So the
learner owns the networks and their targets (plain deep copies), and no TorchRL loss object
is built. `tests/training/test_update.py` checks the update against a written-out plain
torch reference of these steps for every actor and critic, and its critic loss and TD target
against `DDPGLoss`'s on the same networks.

`TrainConfig.algorithm` "td3" makes the same learner TD3 (Fujimoto, van Hoof and Meger 2018,
"Addressing Function Approximation Error in Actor-Critic Methods"): a second critic trained on
the same target, the target taking the smaller of the two target critics' values (clipped
double-Q, against the overestimation a greedy actor exploits), clipped noise on the target
action (smoothing), and the actor and targets moving on every second critic step only.
"""

from __future__ import annotations

import copy
import math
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
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.training import builders
from flockzoo.training.config import TrainConfig
from flockzoo.training.nstep import discount_key

Key = tuple[str, ...]
"""A (nested) tensordict key as a tuple of names."""

TD3_TARGET_NOISE = 0.2
"""TD3's target-policy smoothing: std of the Gaussian noise on the target action (Fujimoto et
al. 2018, their default, in units of the action bound 1)."""
TD3_NOISE_CLIP = 0.5
"""TD3's bound on that noise, per action component."""
TD3_POLICY_DELAY = 2
"""TD3's delay: the actor and the targets move once every this many critic steps."""


def _key(key: str | Sequence[str]) -> Key:
    return (key,) if isinstance(key, str) else tuple(key)


def _single(keys: Sequence[str | Sequence[str]], what: str) -> Key:
    if len(keys) != 1:
        raise ValueError(f"the {what} must write one entry, got out_keys {list(keys)}")
    return _key(keys[0])


def target_copy(module: TensorDictModule) -> TensorDictModule:
    """A target network: a deep copy of `module` that takes no gradient (it moves only by
    the Polyak update and checkpoint loads)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


@contextmanager
def _frozen(params: Sequence[nn.Parameter]) -> Iterator[None]:
    """`params` take no gradient inside the block (the critic's, under the actor's loss: its
    backward pass needs the gradient with respect to the action only), and their
    `requires_grad` flags are restored after."""
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(params, flags, strict=True):
            p.requires_grad_(flag)


class UpdateStats(NamedTuple):
    """What one update reports, as floats (detached from the graph)."""

    q_value: float
    """Mean critic estimate of the sampled actions before the critic's step, in the critic's
    (scaled reward) units."""
    critic_loss: float
    """The TD(0) L2 loss of the critic, before its step."""
    actor_loss: float
    """The actor's loss (minus the updated critic's value of its actions), also while the
    actor is still held back by `actor_warmup_updates`; NaN on TD3's delayed updates, where
    the actor does not step (computing it there only for the log cost a forward pass of
    actor and critic on every second update: an epoch's row averages the others)."""


@dataclass
class Learner:
    """The networks' training state: online and target networks, optimizers, update count.

    The actor, critic and optimizers are shared by every population of a run (a mixed run
    trains one actor on all of them), so a run has one learner. `actor` is the module the
    collectors act with; `actor_target` and `critic_target` are deep copies moved by Polyak
    averaging. For a sample with `s` the actor's and critic's other inputs, `a` the stored
    action, `r` and `terminated` the entries under `"next"` named by `reward_key` and
    `terminated_key` (the root ones for the team critic, the `("robot", ...)` ones, one per
    robot, for the per-robot critics):

    - critic: `mean((Q(s, a) - y)^2)`, `y = r + gamma * (1 - terminated) * Q'(s', mu'(s'))`
      with no gradient through `y`; an n-step transition carries its own discount
      (`gamma^m`, `flockzoo.training.nstep`) in place of gamma;
    - actor: `-mean(Q(s, mu(s)))` with the critic's parameters taking no gradient.

    Each Q is squeezed in its last dim, so the means run over the batch (team critic) or
    the batch and the robots (per-robot critics).
    """

    actor: TensorDictModule
    critic: TensorDictModule
    actor_target: TensorDictModule
    critic_target: TensorDictModule
    optim_actor: torch.optim.Adam
    optim_critic: torch.optim.Adam
    gamma: float
    """The discount of one-step transitions."""
    tau: float
    """The Polyak rate: each update moves the targets this fraction of the way to the
    online networks."""
    reward_key: Key
    terminated_key: Key
    actor_warmup_updates: int = 0
    """Updates that train the critic alone before the actor starts to follow it."""
    updates: int = 0
    """Updates made so far in the run (saved in the checkpoint, so it counts across sessions)."""
    critic2: TensorDictModule | None = None
    """TD3's second critic (None for DDPG): trained on the same target as `critic`, whose
    target network's smaller estimate the target takes. The actor follows `critic` alone."""
    critic2_target: TensorDictModule | None = None
    target_noise: float = 0.0
    """Std of the clipped Gaussian noise on the target action (TD3's smoothing; 0: none)."""
    noise_clip: float = 0.0
    """Bound of that noise, per action component."""
    policy_delay: int = 1
    """Critic steps per actor step and Polyak update (TD3: 2; DDPG: 1)."""
    _polyak: tuple[list[torch.Tensor], list[torch.Tensor]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.actor_in = tuple(_key(k) for k in self.actor.in_keys)
        self.action = _single(self.actor.out_keys, "actor")
        self.critic_in = tuple(_key(k) for k in self.critic.in_keys)
        _single(self.critic.out_keys, "critic")
        if self.action not in self.critic_in:
            raise ValueError("the critic does not read the actor's action")
        self.discount_key = discount_key(self.reward_key)  # n-step transitions only
        if (self.critic2 is None) != (self.critic2_target is None):
            raise ValueError("a second critic needs its target network, and only then")
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be >= 1, got {self.policy_delay}")
        self._critic_params = list(self.critic.parameters())
        moving = [name for name in self._networks() if not name.endswith("_target")]
        online = [p for name in moving for p in getattr(self, name).parameters()]
        targets = [p for name in moving for p in getattr(self, f"{name}_target").parameters()]
        if [t.shape for t in online] != [t.shape for t in targets]:
            raise ValueError("the target networks are not copies of the online networks")
        self._polyak = (targets, online)

    @classmethod
    def build(
        cls,
        config: TrainConfig,
        actor: TensorDictModule,
        critic: TensorDictModule,
        critic2: TensorDictModule | None = None,
    ) -> Learner:
        """The learner of `actor` and `critic` (and TD3's `critic2`, which `config.algorithm`
        "td3" needs): their target copies and one Adam optimizer for the actor and one for
        the critics.

        The targets start as copies of the networks, so any initial weights (`init_actor`)
        must be in `actor` before this is called.
        """
        td3 = config.algorithm == "td3"
        if td3 != (critic2 is not None):
            raise ValueError(
                f"algorithm {config.algorithm!r} takes {'two critics' if td3 else 'one critic'}"
            )
        critic_params = [*critic.parameters(), *(critic2.parameters() if critic2 else ())]
        return cls(
            actor=actor,
            critic=critic,
            actor_target=target_copy(actor),
            critic_target=target_copy(critic),
            # foreach: one call per step for all tensors instead of one per tensor; the same
            # numbers bit for bit on the CPU (checked), less optimizer time (docs/performance.md)
            optim_actor=torch.optim.Adam(actor.parameters(), lr=config.lr_actor, foreach=True),
            # TD3: one optimizer over both critics (disjoint parameters: the same steps as two)
            optim_critic=torch.optim.Adam(critic_params, lr=config.lr_critic, foreach=True),
            gamma=config.gamma,
            tau=config.tau,
            reward_key=builders.reward_key(config.critic),
            terminated_key=builders.terminated_key(config.critic),
            actor_warmup_updates=config.actor_warmup_updates,
            critic2=critic2,
            critic2_target=target_copy(critic2) if critic2 is not None else None,
            target_noise=TD3_TARGET_NOISE if td3 else 0.0,
            noise_clip=TD3_NOISE_CLIP if td3 else 0.0,
            policy_delay=TD3_POLICY_DELAY if td3 else 1,
        )

    # -- the losses ---------------------------------------------------------------------------

    def _act(self, actor: TensorDictModule, sample: TensorDictBase, root: Key) -> torch.Tensor:
        """`actor`'s action from its inputs under `root` (`()` now, `("next",)` next)."""
        return actor.module(*(sample.get((*root, *k)) for k in self.actor_in))

    def _q(
        self, critic: TensorDictModule, sample: TensorDictBase, root: Key, action: torch.Tensor
    ) -> torch.Tensor:
        """`critic`'s Q of `action` with its other inputs under `root`, squeezed in the last
        dim: `(B,)` for the team critic, `(B, n)` for the per-robot ones."""
        inputs = [
            action if key == self.action else sample.get((*root, *key)) for key in self.critic_in
        ]
        return critic.module(*inputs).squeeze(-1)

    def td_target(self, sample: TensorDictBase) -> torch.Tensor:
        """The TD(0) target `y`, without a graph (the order of TorchRL's
        `td0_return_estimate`, so that the floats agree). With TD3's second critic the next
        action carries clipped noise and `Q'` is the smaller of the two target critics'."""
        with torch.no_grad():
            next_action = self._act(self.actor_target, sample, ("next",))
            if self.target_noise > 0.0:
                noise = torch.randn_like(next_action) * self.target_noise
                noise = noise.clamp(-self.noise_clip, self.noise_clip)
                next_action = (next_action + noise).clamp(-1.0, 1.0)
            next_q = self._q(self.critic_target, sample, ("next",), next_action)
            if self.critic2_target is not None:
                next_q = torch.minimum(
                    next_q, self._q(self.critic2_target, sample, ("next",), next_action)
                )
            not_terminated = (~sample.get(self.terminated_key)).int().squeeze(-1)
            # n-step transitions carry their own gamma^m; one-step ones take gamma
            gamma = sample.get(self.discount_key, None)
            gamma = self.gamma if gamma is None else gamma.squeeze(-1)
            return sample.get(self.reward_key).squeeze(-1) + gamma * not_terminated * next_q

    def critic_loss(self, sample: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The critic's L2 TD(0) loss on `sample` (in the graph; with TD3 the sum of both
        critics' losses on the one target) and the first critic's Q of the sampled actions
        (detached)."""
        action = sample.get(self.action)
        pred = self._q(self.critic, sample, (), action)
        target = self.td_target(sample)
        loss = F.mse_loss(pred, target, reduction="none").mean()
        if self.critic2 is not None:
            pred2 = self._q(self.critic2, sample, (), action)
            loss = loss + F.mse_loss(pred2, target, reduction="none").mean()
        return loss, pred.detach()

    def actor_loss(self, sample: TensorDictBase) -> torch.Tensor:
        """Minus the critic's mean value of the actor's actions on `sample`; the graph reaches
        the actor's parameters only (outside a `no_grad` block)."""
        with _frozen(self._critic_params):
            return -self._q(self.critic, sample, (), self._act(self.actor, sample, ())).mean()

    # -- the update ---------------------------------------------------------------------------

    def move_targets(self) -> None:
        """Polyak-average the targets towards the online networks, `target += tau * (online
        - target)` for every parameter (`SoftUpdate`'s step), in one foreach call."""
        with torch.no_grad():
            torch._foreach_lerp_(*self._polyak, self.tau)

    def update(self, sample: TensorDictBase) -> UpdateStats:
        """One DDPG update on `sample` (a replay batch of team transitions): the critic's
        step, then, after `actor_warmup_updates` updates, the actor's step on its loss through
        the updated critic, then the Polyak update of the targets. With TD3's `policy_delay`
        the actor's step and the Polyak update come on every `policy_delay`-th update only.

        Returns:
            The sample's mean Q and the two losses, for the epoch's row.
        """
        loss_critic, pred = self.critic_loss(sample)
        self.optim_critic.zero_grad()
        loss_critic.backward()
        self.optim_critic.step()
        actor_loss = math.nan  # TD3's delayed updates: the critics step alone
        if self.updates % self.policy_delay == 0:
            if self.updates >= self.actor_warmup_updates:
                loss_actor = self.actor_loss(sample)
                self.optim_actor.zero_grad()
                loss_actor.backward()
                self.optim_actor.step()
                actor_loss = float(loss_actor.detach())
            else:  # the critic learns alone; the actor's loss is still reported
                with torch.no_grad():
                    actor_loss = float(self.actor_loss(sample))
            self.move_targets()
        self.updates += 1
        return UpdateStats(
            q_value=float(pred.mean()),
            critic_loss=float(loss_critic.detach()),
            actor_loss=actor_loss,
        )

    # -- checkpoints --------------------------------------------------------------------------

    def _networks(self) -> tuple[str, ...]:
        """The networks a checkpoint holds, by attribute name (TD3's two more after DDPG's)."""
        names = ("actor", "critic", "actor_target", "critic_target")
        return names if self.critic2 is None else (*names, "critic2", "critic2_target")

    def state_dict(self) -> dict[str, dict]:
        """The four networks' and the optimizers' states under the checkpoint's keys
        (`actor`, `critic`, `actor_target`, `critic_target`, `optim_actor`, `optim_critic`,
        and TD3's `critic2`, `critic2_target`);
        the update count is saved beside them as `updates`."""
        state = {name: getattr(self, name).state_dict() for name in self._networks()}
        state["optim_actor"] = self.optim_actor.state_dict()
        state["optim_critic"] = self.optim_critic.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Load what [`state_dict`][flockzoo.training.update.Learner.state_dict] saved, and
        `state["updates"]`. Every network loads in place (`nn.Module.load_state_dict` copies
        into its tensors), so the collectors' actor and the Polyak pairs stay the same tensors.

        Raises:
            KeyError, TypeError, ValueError, RuntimeError: `state` lacks a key or does not fit
                these networks (the caller names the checkpoint).
        """
        for name in self._networks():
            getattr(self, name).load_state_dict(state[name])
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        self.updates = state["updates"]
