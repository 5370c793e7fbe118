"""Builders of the DDPG pieces, each on its own so recipes can swap one (TorchRL style).

`make_env` (from `flockzoo.training.envs`) -> `make_actor` / `make_critic` ->
`make_exploration` -> `make_buffer` -> `make_collector`; the update's learner (networks,
targets, optimizers) is built by `flockzoo.training.update.Learner.build`. The trainer in
`flockzoo.training.loop` only wires them together.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.collectors import MultiSyncCollector
    from torchrl.modules import AdditiveGaussianModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.baselines.perception import Sensing
from flockzoo.envs.torchrl import GROUP, FlockingEnv
from flockzoo.models import (
    make_centralized_critic,
    make_critic,
    make_local_critic,
    make_paper_actor,
    make_per_robot_critic,
    make_residual_actor,
    make_shared_actor,
)
from flockzoo.training.collection import InlineCollector
from flockzoo.training.config import TrainConfig, worker_seed_offset
from flockzoo.training.envs import make_env
from flockzoo.training.nstep import NStepReturns
from flockzoo.training.replay import TransitionReplay

if TYPE_CHECKING:
    from flockzoo.training.distributed import RayCollection

ACTION = (GROUP, "action")

# Keys a transition keeps in the replay buffer (observations are needed by the shared actor,
# the state grid by the critic and the paper actor); the reward and done flags sit at the root
# for the team critic and in the robot group for the per-robot critics.
_COMMON_KEYS = (
    (GROUP, "observation"),
    ACTION,
    "state",
    ("next", GROUP, "observation"),
    ("next", "state"),
)
_PER_ROBOT_KEYS = (
    *_COMMON_KEYS,
    ("next", GROUP, "reward"),
    ("next", GROUP, "done"),
    ("next", GROUP, "terminated"),
)
TRANSITION_KEYS = {
    "team": (*_COMMON_KEYS, ("next", "reward"), ("next", "done"), ("next", "terminated")),
    "centralized": _PER_ROBOT_KEYS,
    "decentralized": _PER_ROBOT_KEYS,
    "grid": _PER_ROBOT_KEYS,
}


def uses_remote_collectors(config: TrainConfig) -> bool:
    """Whether collection runs outside the learner's process (worker processes or Ray), so
    the policy's weights must be sent to the collectors after updates."""
    return config.workers > 1 or config.ray_address is not None


def env_factory(config: TrainConfig, worker: int) -> Callable[[], FlockingEnv]:
    """A picklable-enough closure that builds worker `worker`'s env (own seed)."""

    def build() -> FlockingEnv:
        return make_env(config, seed_offset=worker_seed_offset(worker))

    return build


def make_actor(config: TrainConfig, obs_dim: int) -> TensorDictModule:
    """Shared decentralized MLP actor, residual-on-boids actor, or the paper's CNN actor."""
    if config.actor == "shared":
        return make_shared_actor(obs_dim, config.agents, config.actor_hidden, device=config.device)
    if config.actor == "residual":
        return make_residual_actor(
            obs_dim,
            Sensing.from_config(config.flock_config()),
            config.actor_hidden,
            config.residual_scale,
            base=config.residual_base(),
            safety_radius=config.residual_safety_radius,
            crowd_radius=config.residual_crowd_radius,
            mirror=config.residual_mirror,
            device=config.device,
        )
    # the state grid's channels: 3, and a fourth with the occupancy option
    channels = 4 if config.flock_options().get("state_occupancy", False) else 3
    return make_paper_actor(config.agents, in_channels=channels, device=config.device)


def make_critic_module(
    config: TrainConfig, state_channels: int, obs_dim: int | None = None
) -> TensorDictModule:
    """The critic `config.critic` names (TrainConfig.critic): the ones that read a robot's own
    observation ("centralized", "decentralized") need `obs_dim`."""
    if config.critic in ("centralized", "decentralized"):
        if obs_dim is None:
            raise ValueError(f"the {config.critic} critic needs obs_dim")
        if config.critic == "centralized":
            return make_centralized_critic(
                config.agents, obs_dim, state_channels, config.actor_hidden, device=config.device
            )
        return make_local_critic(obs_dim, config.actor_hidden, device=config.device)
    build = make_critic if config.critic == "team" else make_per_robot_critic
    return build(config.agents, state_channels=state_channels, device=config.device)


def make_exploration(config: TrainConfig, env: FlockingEnv) -> AdditiveGaussianModule:
    """Gaussian action noise annealed from `noise_sigma` to `noise_sigma_end`."""
    return AdditiveGaussianModule(
        spec=env.full_action_spec_unbatched[ACTION].to(config.device),
        sigma_init=config.noise_sigma,
        sigma_end=config.noise_sigma_end,
        annealing_num_steps=config.derived.noise_anneal_frames,
        action_key=ACTION,
        device=config.device,
    )


def make_buffer(config: TrainConfig) -> TransitionReplay:
    """Uniform replay over every transition kept in memory: the ring and the draws of
    TorchRL's `ReplayBuffer(LazyTensorStorage, RandomSampler)`, sampled without its layers
    ([`TransitionReplay`][flockzoo.training.replay.TransitionReplay])."""
    return TransitionReplay(config.derived.buffer_size, config.batch_size, config.device)


def make_returns(config: TrainConfig) -> NStepReturns | None:
    """The n-step window of `n_step` > 1 ([`flockzoo.training.nstep`][flockzoo.training.nstep]),
    None for one-step transitions."""
    if config.n_step == 1:
        return None
    return NStepReturns(config.n_step, config.gamma, reward_key(config.critic))


def make_collector(
    config: TrainConfig, env: FlockingEnv, policy: TensorDictSequential
) -> InlineCollector | MultiSyncCollector | RayCollection:
    """One in-process collector over the batched env, `workers` synchronous processes, or
    `ray_collectors` remote collectors on the Ray cluster at `ray_address`.

    The in-process one is [`InlineCollector`][flockzoo.training.collection.InlineCollector]:
    TorchRL `Collector`'s batches, bit for bit, at a fraction of its per-step cost."""
    derived = config.derived
    if config.ray_address is not None:
        # lazy, not a cycle (distributed does not import this module): a run without an
        # address never loads the Ray side (tests/training/test_distributed.py)
        from flockzoo.training.distributed import RayCollection

        return RayCollection(config, policy)
    if config.workers == 1:
        return InlineCollector(env, policy, derived.frames_per_batch)
    return MultiSyncCollector(
        [env_factory(config, w) for w in range(config.workers)],
        policy,
        frames_per_batch=derived.frames_per_batch,
        total_frames=-1,
        device=config.device,
        cat_results="stack",
        auto_register_policy_transforms=False,
    )


def team_transitions(
    batch: TensorDictBase,
    reward_scale: float,
    reward_offset: float = 0.0,
    critic: str = "team",
    *,
    goal_value: float = 0.0,
) -> TensorDictBase:
    """Flatten a collector batch to transitions with the learning reward
    ([`learning_steps`][flockzoo.training.builders.learning_steps], then one batch dim)."""
    return learning_steps(
        batch, reward_scale, reward_offset, critic, goal_value=goal_value
    ).reshape(-1)


def learning_steps(
    batch: TensorDictBase,
    reward_scale: float,
    reward_offset: float = 0.0,
    critic: str = "team",
    *,
    goal_value: float = 0.0,
) -> TensorDictBase:
    """A collector batch (its batch dims kept) with the learning reward, holding the keys a
    transition keeps (TRANSITION_KEYS).

    The team critic values the whole flock, so its reward (at the root) is the mean of the
    robots' rewards (identical to each robot's under the default team reward); the per-robot
    critics keep each robot's reward in the group. Either is centred and scaled:
    `(r - reward_offset) * reward_scale`, and a transition that ends its episode at the goal
    (`terminated`: no bootstrap in the TD target) adds `goal_value`, the discounted value
    of staying at the cap forever ([`goal_value`][flockzoo.training.Derived.goal_value]).
    Without it every step's learning reward is >= 0 under flock_v0, so ending the episode
    forfeits the future ones and the best policy avoids the goal (docs/environment.md).
    """
    steps = batch.select(*TRANSITION_KEYS["team"], *TRANSITION_KEYS["decentralized"], strict=False)
    robot_reward = (steps.get(("next", GROUP, "reward")) - reward_offset) * reward_scale
    if goal_value:
        arrived = steps.get(("next", GROUP, "terminated"))  # (..., n, 1), all robots at once
        robot_reward = robot_reward + goal_value * arrived.to(robot_reward.dtype)
    if critic == "team":
        steps.set(("next", "reward"), robot_reward.mean(-2))  # (..., 1)
    else:
        steps.set(("next", GROUP, "reward"), robot_reward)  # (..., n, 1)
    return steps.select(*TRANSITION_KEYS[critic])


def reward_key(critic: str) -> tuple[str, ...]:
    """The learning reward's key of a transition for `critic`."""
    return ("next", "reward") if critic == "team" else ("next", GROUP, "reward")


def terminated_key(critic: str) -> tuple[str, ...]:
    """The key of a transition's `terminated` flag (no bootstrap) for `critic`: the root's for
    the team critic, each robot's for the per-robot critics."""
    return ("next", "terminated") if critic == "team" else ("next", GROUP, "terminated")


def exploration_policy(
    actor: TensorDictModule, noise: AdditiveGaussianModule
) -> TensorDictSequential:
    return TensorDictSequential(actor, noise)
