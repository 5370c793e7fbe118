"""DDPG on the PettingZoo env through ``torchrl.envs.PettingZooWrapper``, written out in TorchRL.

What it shows: the recipe a TorchRL user copies to train on any PettingZoo ``ParallelEnv``,
here flockzoo's, with no flockzoo training code. The wrapper groups ``robot_0`` ...
``robot_{n-1}`` into one group ``"robot"`` (tensors ``("robot", "observation")`` of shape
(n, obs_dim), ``("robot", "action")``, ``("robot", "reward")``, ``("robot", "done")``) and,
with ``return_state=True``, puts the env's global ``state()`` grid at the root as ``"state"``.

* actor: one MLP shared by every robot (``MultiAgentMLP(share_params=True,
  centralized=False)``): each robot acts from its own observation, which is what runs on a
  real robot; ``TanhDelta`` bounds the action to the action spec;
* critic, for training only: one Q per robot from its own observation and action plus the
  global state grid (:func:`make_critic`), parameters shared;
* reward: flockzoo's ``per_agent_reward=True`` option pays each robot for its own alignment
  with the path. Under the default shared team reward a robot's action moves the reward by
  1/n of its effect: with it (and a critic over the state and the joint action) this loop
  did not learn in 20,000 frames; with per-robot rewards it reaches the reward cap within
  about 1,000 (measured numbers in ``examples/README.md``);
* exploration: ``AdditiveGaussianModule`` (annealed Gaussian noise);
* the loop: ``Collector`` -> ``ReplayBuffer.extend`` -> ``DDPGLoss`` updates -> ``SoftUpdate``
  -> log, then a noise-free evaluation rollout.

Rewards are rescaled by a ``RewardScaling`` transform from [R0, R_max] = [100, 200] to [0, 1]
(the critic learns the part that depends on the policy, not a large constant); logs show env
units, the mean over robots. flockzoo's own trainer (``examples/train_ddpg.py``) does this job
on the natively batched ``FlockingEnv`` with the paper's CNN critic; this env steps one world.

Run it::

    python examples/torchrl_pettingzoo_wrapper.py                   # 9 robots, 5,000 frames
    python examples/torchrl_pettingzoo_wrapper.py --tiny --out /tmp/ex   # 100 frames: seconds

Writes ``torchrl_ddpg_actor.pt`` (the actor's state dict) into ``--out``; the last line
printed is the evaluation as ``key=value`` pairs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from pettingzoo import ParallelEnv
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, ReplayBuffer
from torchrl.envs import PettingZooWrapper, RewardScaling, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import (
    AdditiveGaussianModule,
    MultiAgentMLP,
    ProbabilisticActor,
    TanhDelta,
)
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

import flockzoo
from flockzoo.task import ObservationLayout

GROUP = "robot"
"""The group PettingZooWrapper forms from the agent names robot_0 ... robot_{n-1}."""
OBS, ACTION, REWARD = (GROUP, "observation"), (GROUP, "action"), (GROUP, "reward")
Q_VALUE, CRITIC_IN = (GROUP, "state_action_value"), (GROUP, "critic_input")

REWARD_LOC, REWARD_SCALE = -1.0, 0.01
"""Learning reward = env reward * REWARD_SCALE + REWARD_LOC: R0 = 100 -> 0, the cap 200 -> 1."""


class CriticInput(nn.Module):
    """Each robot's critic input: its observation, its action and the global state grid.

    obs (..., n, obs_dim), action (..., n, 2), state (..., k, k, C) -> (..., n, obs_dim + 2 +
    k k C). The grid, flattened, is repeated for every robot; the robots' own entries say
    whose Q it is.
    """

    def forward(self, obs: torch.Tensor, action: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        grid = state.flatten(-3).unsqueeze(-2).expand(*obs.shape[:-1], -1)  # (..., n, k k C)
        return torch.cat([obs, action, grid], dim=-1)


def make_env(flock: ParallelEnv, seed: int) -> TransformedEnv:
    """A PettingZoo ParallelEnv -> TorchRL env with the global state and rescaled rewards."""
    env = PettingZooWrapper(flock, return_state=True, seed=seed)
    return TransformedEnv(env, RewardScaling(REWARD_LOC, REWARD_SCALE, in_keys=[REWARD]))


def make_actor(env: TransformedEnv, hidden: int) -> ProbabilisticActor:
    """Shared decentralized actor: observation (n, obs_dim) -> bounded action (n, 2)."""
    spec = env.full_action_spec_unbatched[ACTION]
    net = MultiAgentMLP(
        n_agent_inputs=env.full_observation_spec_unbatched[OBS].shape[-1],
        n_agent_outputs=spec.shape[-1],
        n_agents=spec.shape[0],
        centralized=False,
        share_params=True,
        depth=2,
        num_cells=hidden,
        activation_class=nn.ReLU,
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[OBS], out_keys=[(GROUP, "param")]),
        spec=spec,
        in_keys=[(GROUP, "param")],
        out_keys=[ACTION],
        distribution_class=TanhDelta,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=False,
    )


def make_critic(env: TransformedEnv, hidden: int) -> TensorDictSequential:
    """Per-robot Q from own observation and action plus the global state, parameters shared.

    The state is what ``return_state=True`` adds and what no robot sees: training may use it,
    acting does not (centralized training, decentralized execution).
    """
    obs_dim = env.full_observation_spec_unbatched[OBS].shape[-1]
    state_size = env.full_observation_spec_unbatched["state"].shape.numel()
    net = MultiAgentMLP(
        n_agent_inputs=obs_dim + 2 + state_size,
        n_agent_outputs=1,
        n_agents=env.full_action_spec_unbatched[ACTION].shape[0],
        centralized=False,  # each robot's own row; True would give every robot one shared Q
        share_params=True,
        depth=2,
        num_cells=hidden,
        activation_class=nn.ReLU,
    )
    return TensorDictSequential(
        TensorDictModule(CriticInput(), in_keys=[OBS, ACTION, "state"], out_keys=[CRITIC_IN]),
        TensorDictModule(net, in_keys=[CRITIC_IN], out_keys=[Q_VALUE]),
    )


def make_exploration(env: TransformedEnv, frames: int) -> AdditiveGaussianModule:
    """Gaussian action noise, sigma 0.3 -> 0.05 over the first half of training."""
    return AdditiveGaussianModule(
        spec=env.full_action_spec_unbatched[ACTION],
        sigma_init=0.3,
        sigma_end=0.05,
        annealing_num_steps=frames // 2,
        action_key=ACTION,
    )


def make_loss(
    actor: ProbabilisticActor, critic: TensorDictModule, gamma: float, tau: float
) -> tuple[DDPGLoss, SoftUpdate]:
    """DDPG with target actor and critic; value, reward and done flags are per robot."""
    loss = DDPGLoss(actor_network=actor, value_network=critic, delay_actor=True, delay_value=True)
    loss.set_keys(
        state_action_value=Q_VALUE,
        reward=REWARD,
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau)


def env_units(learning_reward: float) -> float:
    """Undo the RewardScaling transform, for logs in the env's reward units."""
    return (learning_reward - REWARD_LOC) / REWARD_SCALE


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=9, help="robots (agents)")
    parser.add_argument("--scenario", default="open", help="registered name or GeoJSON file")
    parser.add_argument("--max-cycles", type=int, default=None, help="episode length")
    parser.add_argument("--frames", type=int, default=None, help="env steps of training")
    parser.add_argument("--frames-per-batch", type=int, default=None, help="steps per batch")
    parser.add_argument("--hidden", type=int, default=256, help="hidden width of both nets")
    parser.add_argument("--batch-size", type=int, default=32, help="transitions per update")
    parser.add_argument("--lr", type=float, default=3e-4, help="Adam lr of both nets")
    parser.add_argument("--gamma", type=float, default=0.9, help="discount factor")
    parser.add_argument("--tau", type=float, default=0.005, help="Polyak factor of targets")
    parser.add_argument("--seed", type=int, default=0, help="seed of torch and the env")
    parser.add_argument("--tiny", action="store_true", help="100 frames: seconds")
    parser.add_argument("--out", default="runs/examples", help="folder for the actor weights")
    args = parser.parse_args(argv)
    args.max_cycles = args.max_cycles or (50 if args.tiny else 1000)
    args.frames = args.frames or (100 if args.tiny else 5_000)
    args.frames_per_batch = args.frames_per_batch or 50
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)  # small nets, batch 32: more threads only contend

    flock = flockzoo.parallel_env(
        n_agents=args.agents,
        scenario=args.scenario,
        max_cycles=args.max_cycles,
        per_agent_reward=True,  # each robot's reward is its own alignment: see the docstring
    )
    env = make_env(flock, args.seed)
    actor = make_actor(env, args.hidden)
    critic = make_critic(env, args.hidden)
    noise = make_exploration(env, args.frames)
    collector = Collector(
        env,
        TensorDictSequential(actor, noise),
        frames_per_batch=args.frames_per_batch,
        total_frames=args.frames,
        auto_register_policy_transforms=True,  # torchrl >= 0.15's default, stated for 0.14
    )
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(args.frames), sampler=RandomSampler(), batch_size=args.batch_size
    )
    loss, target_update = make_loss(actor, critic, args.gamma, args.tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=args.lr)
    optim_critic = torch.optim.Adam(loss.value_network_params.values(True, True), lr=args.lr)

    print(f"{'frames':>7} {'reward':>8} {'q_value':>9} {'critic_loss':>12} {'actor_loss':>11}")
    frames = 0
    for batch in collector:  # batch: (frames_per_batch,) transitions, robots in the group
        buffer.extend(batch.reshape(-1))
        frames += batch.numel()
        noise.step(batch.numel())
        for _ in range(batch.numel()):  # one update per env step (the paper's ratio)
            sample = buffer.sample()
            out = loss(sample)
            # Both backward passes before either step: the actor's loss goes through the
            # critic's current weights, which an earlier critic step would change in place.
            optim_critic.zero_grad()
            optim_actor.zero_grad()
            out["loss_value"].backward()
            out["loss_actor"].backward()  # DDPGLoss detaches the critic here: actor grads only
            optim_critic.step()
            optim_actor.step()
            target_update.step()
        reward = batch.get(("next", *REWARD)).mean().item()
        print(
            f"{frames:7d} {env_units(reward):8.2f} "
            f"{out['pred_value'].mean().item():9.4f} {out['loss_value'].item():12.4g} "
            f"{out['loss_actor'].item():11.4g}"
        )
    collector.shutdown()

    # Evaluation: the actor alone (deterministic, no noise), one episode from a fresh reset.
    layout = ObservationLayout(flock.config.lidar_beams)  # named slices of the observation
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(args.max_cycles, actor, break_when_any_done=True)
    nxt = rollout.get("next")
    summary = {
        "steps": rollout.numel(),
        "reward": env_units(nxt.get(REWARD).mean().item()),
        # alignment A = mean cos(heading - path tangent), each robot's own observation entry
        "alignment": nxt.get(OBS)[..., layout.heading_error_cos].mean().item(),
        "reached_goal": int(nxt.get("terminated").any()),
    }
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.save(actor.state_dict(), out_dir / "torchrl_ddpg_actor.pt")
    print(f"wrote {out_dir / 'torchrl_ddpg_actor.pt'}")
    print("eval " + " ".join(f"{k}={v:.4g}" for k, v in summary.items()))
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
