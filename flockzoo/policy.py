"""What flockzoo calls a policy, and a factory of policies: the one definition of both.

Every evaluation, sweep, tuning study and render takes a [`Policy`][flockzoo.policy.Policy];
every sweep cell builds one from a [`PolicyFactory`][flockzoo.policy.PolicyFactory]. Both are
structural (`typing.Protocol`): any callable with the right signature is one, nothing to
subclass. The scripted baselines ([`ScriptedPolicy`][flockzoo.baselines.ScriptedPolicy]), the
shipped networks ([`PretrainedPolicy`][flockzoo.pretrained.PretrainedPolicy]), trained
checkpoints (`flockzoo.training.policy.as_policy`) and a plain function all qualify.

A leaf module on torch alone (the base install without extras imports it);
`flockzoo.evaluation` and `flockzoo.baselines` re-export both names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import torch

if TYPE_CHECKING:
    from flockzoo.config import FlockConfig


class Policy(Protocol):
    """`policy(obs, state) -> action` on batched tensors, called positionally.

    Shapes, for B worlds of n robots:

    * `obs` (B, n, D): each robot's own observation
      ([`ObservationLayout`][flockzoo.task.ObservationLayout], D = its `size`);
    * `state` (B, k, k, C): the global state grid of the centralized critic and actor
      ([`BatchedFlock.state`][flockzoo.batched.BatchedFlock.state]);
    * returns `action` (B, n, 2) in [-1, 1]: desired forward and lateral velocity / v_max.

    A decentralized policy (scripted baselines, the shared actor) ignores `state`; the
    paper's centralized actor ignores `obs`. Evaluation calls it under `torch.no_grad()`.
    """

    def __call__(self, obs: torch.Tensor, state: torch.Tensor, /) -> torch.Tensor: ...


class PolicyFactory(Protocol):
    """`factory(config, seed) -> policy`: a fresh [`Policy`][flockzoo.policy.Policy] per cell.

    A sweep calls it once per (scenario, population size, seed) cell with that cell's
    [`FlockConfig`][flockzoo.config.FlockConfig] (sensor ranges, beam count) and seed, so a
    stochastic policy restarts its own generator and a cell's row depends only on the cell.
    """

    def __call__(self, config: FlockConfig, seed: int, /) -> Policy: ...


__all__ = ["Policy", "PolicyFactory"]
