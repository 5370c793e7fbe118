"""TorchRL's own DDPG loss over flockzoo's networks: the anchor the learner's losses are checked
against, and the writer of the checkpoint layout of the trainer that kept this loss."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives import DDPGLoss

from flockzoo.models import ROBOT_VALUE_KEY


def ddpg_loss(
    actor: TensorDictModule,
    critic: TensorDictModule,
    actor_target: TensorDictModule,
    critic_target: TensorDictModule,
    critic_kind: str,
    gamma: float,
) -> DDPGLoss:
    """`DDPGLoss` over `actor` and `critic`, with the keys of `critic_kind` (the per-robot
    critics read the robots' rewards and flags) and its target parameters set to the targets'."""
    loss = DDPGLoss(
        actor_network=actor,
        value_network=critic,
        delay_actor=True,
        delay_value=True,
        loss_function="l2",
    )
    if critic_kind != "team":
        loss.set_keys(
            state_action_value=ROBOT_VALUE_KEY,
            reward=("robot", "reward"),
            done=("robot", "done"),
            terminated=("robot", "terminated"),
        )
    loss.make_value_estimator(gamma=gamma)
    with torch.no_grad():
        for params, target in (
            (loss.target_actor_network_params, actor_target),
            (loss.target_value_network_params, critic_target),
        ):
            for key, tensor in params.items(True, True):
                tensor.copy_(target.get_parameter(".".join(key)))
    return loss
