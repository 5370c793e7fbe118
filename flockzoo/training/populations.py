"""What a run keeps per population, and the state of every generator it draws from.

A population is one (scenario, size) pair of a run (`TrainConfig.populations`): its env,
exploration noise, collector and replay buffer. The actor, critic, loss and optimizers are
shared by every population ([`flockzoo.training.update.Learner`][flockzoo.training.update.Learner]);
a run with one size and one scenario has one population.
"""

from __future__ import annotations

import random
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModule
    from torchrl.modules import AdditiveGaussianModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.envs.torchrl import FlockingEnv
from flockzoo.training import builders
from flockzoo.training.config import TrainConfig
from flockzoo.training.nstep import NStepReturns
from flockzoo.training.replay import TransitionReplay


@dataclass
class Population:
    """One population's env, exploration noise, collector and replay buffer.

    The shared actor and the per-robot critics do not depend on n, and no actor or
    critic depends on the map, so one set of networks serves every population
    ([`check_same_shapes`][flockzoo.training.populations.check_same_shapes]).
    """

    agents: int
    scenario: str
    env: FlockingEnv
    noise: AdditiveGaussianModule
    collector: Any
    buffer: TransitionReplay
    remote: bool
    """Whether collection runs outside this process (then weights are pushed after updates
    and the env generators are not part of the checkpoint)."""
    returns: NStepReturns | None = None
    """The n-step window of this population's episodes (None: one-step transitions)."""
    _batches: Iterator[TensorDictBase] | None = None

    @classmethod
    def build(cls, config: TrainConfig, env: FlockingEnv, actor: TensorDictModule) -> Population:
        """The per-population pieces for `config` (a one-population config,
        `TrainConfig.for_population`), collecting with `actor` plus this population's noise."""
        noise = builders.make_exploration(config, env)
        policy = builders.exploration_policy(actor, noise)
        return cls(
            agents=config.agents,
            scenario=config.scenario,
            env=env,
            noise=noise,
            collector=builders.make_collector(config, env, policy),
            buffer=builders.make_buffer(config),
            remote=builders.uses_remote_collectors(config),
            returns=builders.make_returns(config),
        )

    def next_batch(self) -> TensorDictBase:
        """The collector's next batch (one iterator for the whole run, so a worker's episodes
        carry on across epochs until the loop resets them)."""
        if self._batches is None:
            self._batches = iter(self.collector)
        return next(self._batches)

    @property
    def local_env(self) -> FlockingEnv | None:
        """The env whose generator this process owns (None for remote collection)."""
        return None if self.remote else self.env


def check_same_shapes(config: TrainConfig, envs: Sequence[FlockingEnv]) -> None:
    """Check that every population's observations and state grid fit one actor and critic.

    The size-free networks take any n, and no map changes a shape (observations are local,
    the state grid normalises positions by the scenario's bounds); checked, not assumed, for
    scenario files.

    Raises:
        ValueError: a population's observation size or state channels differ from the
            first population's (names both).
    """
    first = envs[0].core
    for (scenario, n), env in zip(config.populations, envs, strict=True):
        core = env.core
        if core.obs_dim != first.obs_dim or core.state_shape[-1] != first.state_shape[-1]:
            raise ValueError(
                f"TrainConfig.scenario_mix: scenario {scenario!r} (n = {n}) gives observations "
                f"of {core.obs_dim} values and {core.state_shape[-1]} state channels, the "
                f"first population ({config.scenario!r}) {first.obs_dim} and "
                f"{first.state_shape[-1]}: one actor and critic cannot serve both"
            )


def rng_state(populations: Sequence[Population]) -> dict:
    """Every generator's state as tensors and plain Python values (weights-only loadable):
    torch's and Python's global generators and each local env's."""
    return {
        "torch": torch.get_rng_state(),
        "python": random.getstate(),
        "envs": [p.local_env.core.rng_state() if p.local_env else None for p in populations],
    }


def set_rng_state(state: dict, populations: Sequence[Population]) -> None:
    """Restore what [`rng_state`][flockzoo.training.populations.rng_state] saved."""
    torch.set_rng_state(state["torch"])
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    for population, env_state in zip(populations, state["envs"], strict=False):
        if population.local_env is not None and env_state is not None:
            population.local_env.core.set_rng_state(env_state)
