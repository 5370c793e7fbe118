"""Actors and critics for DDPG on the flocking env (docs/training.md).

- [`make_shared_actor`][flockzoo.models.make_shared_actor]: `("robot", "observation")` ->
  `("robot", "action")`
- [`make_residual_actor`][flockzoo.models.make_residual_actor]: `("robot", "observation")` ->
  `("robot", "action")`, the tuned boids plus a learned correction
- [`make_paper_actor`][flockzoo.models.make_paper_actor]: `"state"` -> `("robot", "action")`
- [`make_critic`][flockzoo.models.make_critic]: `"state"`, `("robot", "action")` ->
  `"state_action_value"`
- [`make_per_robot_critic`][flockzoo.models.make_per_robot_critic]: `"state"`, `("robot", "action")`
  -> `("robot", "state_action_value")`
- [`make_local_critic`][flockzoo.models.make_local_critic]: `("robot", "observation")`,
  `("robot", "action")` -> `("robot", "state_action_value")` (decentralized)

Every model accepts any leading batch dims: (..., n, D) observations, (..., k, k, C) state
grids, (..., n, 2) actions. The shared actor is the default (decentralized, any n, exportable
to one robot with [`flockzoo.export`][flockzoo.export]); the CNN actor is the paper-faithful option.
"""

from __future__ import annotations

from torch import nn

from flockzoo.models.actors import (
    ACTION_KEY,
    OBS_KEY,
    STATE_KEY,
    PaperActor,
    ResidualBoidsNet,
    SharedActorNet,
    make_paper_actor,
    make_residual_actor,
    make_shared_actor,
    residual_actor,
)
from flockzoo.models.centralized_critic import CentralizedCritic, make_centralized_critic
from flockzoo.models.critics import (
    PAPER_CRITIC_PARAMETERS,
    ROBOT_VALUE_KEY,
    VALUE_KEY,
    CentralCritic,
    PerRobotCritic,
    make_critic,
    make_per_robot_critic,
    scatter_actions,
)
from flockzoo.models.local_critic import LocalCritic, make_local_critic

__all__ = [
    "ACTION_KEY",
    "OBS_KEY",
    "PAPER_CRITIC_PARAMETERS",
    "ROBOT_VALUE_KEY",
    "STATE_KEY",
    "VALUE_KEY",
    "CentralCritic",
    "CentralizedCritic",
    "LocalCritic",
    "PaperActor",
    "PerRobotCritic",
    "ResidualBoidsNet",
    "SharedActorNet",
    "count_parameters",
    "make_centralized_critic",
    "make_critic",
    "make_local_critic",
    "make_paper_actor",
    "make_per_robot_critic",
    "make_residual_actor",
    "make_shared_actor",
    "residual_actor",
    "scatter_actions",
]


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    """Number of scalar parameters of `module` (a tensor shared by two layers counts once).

    The paper sizes its networks by this number (227,270 for the actor at n = 100), so the
    tests pin it.
    """
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
