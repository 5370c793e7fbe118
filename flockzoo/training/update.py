"""The DDPG update: one gradient step of the critic and the actor, then the target networks.

[`Learner`][flockzoo.training.update.Learner] holds what the update changes: TorchRL's
`DDPGLoss` (the actor, the critic and their target copies), the `SoftUpdate` that moves the
targets, one Adam optimizer for each network and the count of updates made. Its
[`update`][flockzoo.training.update.Learner.update] is the whole algorithm step, the
counterpart of the `update(sampled_tensordict)` function of TorchRL's
`sota-implementations/ddpg/ddpg.py`; the loop ([`flockzoo.training.loop`][flockzoo.training.loop])
only decides which replay buffer each sample comes from and when.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModule
    from torchrl.objectives import DDPGLoss, SoftUpdate
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.training import builders
from flockzoo.training.config import TrainConfig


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
    trains one actor on all of them), so a run has one learner.
    """

    loss: DDPGLoss
    target_updater: SoftUpdate
    optim_actor: torch.optim.Adam
    optim_critic: torch.optim.Adam
    actor_warmup_updates: int = 0
    """Updates that train the critic alone before the actor starts to follow it."""
    updates: int = 0
    """Updates made so far in the run (saved in the checkpoint, so it counts across sessions)."""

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
            optim_actor=torch.optim.Adam(
                loss.actor_network_params.values(True, True), lr=config.lr_actor
            ),
            optim_critic=torch.optim.Adam(
                loss.value_network_params.values(True, True), lr=config.lr_critic
            ),
            actor_warmup_updates=config.actor_warmup_updates,
        )

    def update(self, sample: TensorDictBase) -> UpdateStats:
        """One DDPG update on `sample` (a replay batch of team transitions).

        The critic always takes a step; the actor only after `actor_warmup_updates` updates
        (its loss is then added to the critic's, one backward pass for both: the two losses
        touch disjoint parameters, since the critic's loss uses the *target* actor and the
        actor's loss sees the critic's parameters detached). The targets then move by
        Polyak averaging.

        Returns:
            The sample's mean Q and the two losses, for the epoch's row.
        """
        out = self.loss(sample)
        train_actor = self.updates >= self.actor_warmup_updates
        self.optim_actor.zero_grad()
        self.optim_critic.zero_grad()
        total = out["loss_value"]
        if train_actor:
            total = total + out["loss_actor"]
        total.backward()
        self.optim_critic.step()
        if train_actor:
            self.optim_actor.step()
        self.target_updater.step()
        self.updates += 1
        return UpdateStats(
            q_value=float(out["pred_value"].detach().mean()),
            critic_loss=float(out["loss_value"].detach()),
            actor_loss=float(out["loss_actor"].detach()),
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

        Raises:
            KeyError, TypeError, ValueError, RuntimeError: `state` lacks a key or does not fit
                these networks (the caller names the checkpoint).
        """
        self.loss.load_state_dict(state["loss"])
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        self.updates = state["updates"]
