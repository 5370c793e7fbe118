"""DDPG on the native batched ``FlockingEnv``, written as a TorchRL sota-implementation.

What it shows: the card's system (one actor MLP shared by every robot, acting from the robot's
own observation; a centralized critic, for training only) trained on the benchmark's ``open``
task with TorchRL's own machinery and nothing of flockzoo's trainer: ``Collector`` ->
``TensorDictReplayBuffer(LazyTensorStorage)`` -> ``DDPGLoss`` -> ``SoftUpdate``. The file has
the shape of TorchRL's ``sota-implementations/ddpg``: ``make_env``, ``make_model``,
``make_loss``, ``make_collector``, ``make_replay_buffer`` and a ``main`` loop.

* env: :class:`flockzoo.envs.torchrl.FlockingEnv` with the task's options (9 robots, 1,000
  steps) plus ``per_agent_reward=True``: each robot is paid its own share of the flock_v1
  cost (progress along the navigation field, alignment, contacts). Under the team reward a
  robot's action moves its reward by 1/n of its effect (the credit-assignment failure in
  ``docs/results.md``);
* actor: :class:`flockzoo.nets.actor.SharedActorNet` (256-256 ReLU, tanh output), the net of
  ``flockzoo train --actor shared``, so the saved weights are that net's;
* critic: one Q per robot, MADDPG's centralized critic with parameters shared over robots
  (``MultiAgentMLP(centralized=False, share_params=True)`` over :class:`CriticInput`): robot
  i's Q reads its own observation and action *and* every robot's observation and action. Not
  TorchRL's ``MultiAgentMLP(centralized=True, share_params=True)``: that gives every robot the
  same Q, one team value, and brings the 1/n credit problem back;
* exploration: ``AdditiveGaussianModule``, sigma 0.2 -> 0.05 over the first half of the frames;
* updates: one per world step, batch 32, Adam 3e-4, TD(0) with gamma 0.999, tau 0.005, the
  settings of ``flockzoo train`` (so the two wall times compare like for like);
* selection: every ``--eval-every`` frames (1,000) the actor runs noise-free on 8 episodes of
  the task's *training* spawns and the best weights are kept, as ``flockzoo train`` keeps
  ``checkpoints/best.pt``: DDPG's last actor is not always its best.

The trained actor is then scored by :func:`flockzoo.bench.score` on ``open``'s 16 held-out
episodes (8 spawns x evaluation seeds 0 and 1), beside the shipped scripted references: the
numbers ``flockzoo bench --policy boids --tasks open`` reports.

Needs the ``train`` extra (TorchRL) and the benchmark's statistics (rliable)::

    pip install -e ".[train,bench-stats]"        # from a source checkout

Run it::

    python examples/torchrl_ddpg.py --out runs/examples             # 4,000 frames
    python examples/torchrl_ddpg.py --tiny --out /tmp/ex            # 200 frames: seconds

A frame is one world step (9 robots). Writes ``torchrl_ddpg_actor.pt`` (the
``SharedActorNet`` state dict, ``torch.load(..., weights_only=True)``) into ``--out``; the last
lines printed are ``key=value`` summaries: ``policy=torchrl_ddpg`` first, then the references.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.modules import AdditiveGaussianModule, MultiAgentMLP
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators
from tqdm import tqdm

from flockzoo import bench
from flockzoo.envs.torchrl import GROUP, FlockingEnv
from flockzoo.nets.actor import SharedActorNet
from flockzoo.policy import Policy

TASK = "open"
"""The benchmark task trained on and scored on."""

TRAIN_OPTIONS = {"per_agent_reward": True}
"""Options added to the task's for training only (scoring uses the task as it is)."""

REFERENCES = ("boids", "field", "zero")
"""Shipped references printed beside the result (the same scored episodes)."""

REPORT_KEYS = (
    "score",
    "score_low",
    "score_high",
    "success",
    "time_to_goal",
    "time_bound",
    "contacts_per_robot_min",
)
"""Columns of a benchmark row printed per policy (score_low / score_high: its 95 % interval)."""

SELECT_SEED = 1
"""Seed of the selection episodes: training spawns (1000 x seed + index, via
``bench.run_task(..., training_maps=1)``), never the scored ones (from 2,000,000,000)."""

OBS, ACTION, REWARD = (GROUP, "observation"), (GROUP, "action"), (GROUP, "reward")
Q_VALUE, CRITIC_IN = (GROUP, "state_action_value"), (GROUP, "critic_input")


class CriticInput(nn.Module):
    """Robot i's critic input: its own (observation, action), then every robot's.

    obs (..., n, D), action (..., n, 2) -> (..., n, (D + 2) (n + 1)). The joint part is the
    same for every robot and makes the critic centralized (it sees the whole flock, which no
    robot does when acting); the own part in front says whose Q it is, so one shared MLP can
    give each robot its own value.
    """

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        own = torch.cat([obs, action], dim=-1)  # (..., n, D + 2)
        joint = own.flatten(-2).unsqueeze(-2).expand(*own.shape[:-1], -1)  # (..., n, n (D + 2))
        return torch.cat([own, joint], dim=-1)


def make_env(num_envs: int, seed: int, max_cycles: int | None = None) -> FlockingEnv:
    """B worlds of the task, stepped in one call; per-robot rewards for the per-robot Q."""
    kwargs = {**bench.get_task(TASK).env_kwargs(), **TRAIN_OPTIONS}
    if max_cycles is not None:  # --tiny: short episodes, so a few hundred frames see resets
        kwargs["max_cycles"] = max_cycles
    return FlockingEnv(num_envs=num_envs, seed=seed, **kwargs)


def make_model(
    env: FlockingEnv, hidden: int, sigma: float, sigma_end: float, frames: int
) -> tuple[TensorDictModule, TensorDictSequential, TensorDictSequential]:
    """The actor, the critic and the exploration policy (actor, then Gaussian noise).

    The actor is flockzoo's ``SharedActorNet``: robot i's action depends on its own
    observation only, so the trained net runs on one robot. The noise anneals over the
    first half of the frames, as ``flockzoo train``'s does.
    """
    obs_dim = env.observation_spec[OBS].shape[-1]
    n = env.n_agents
    action_spec = env.full_action_spec_unbatched[ACTION]
    actor = TensorDictModule(
        SharedActorNet(obs_dim, (hidden, hidden)), in_keys=[OBS], out_keys=[ACTION]
    )
    per_robot = obs_dim + action_spec.shape[-1]
    q_net = MultiAgentMLP(
        n_agent_inputs=per_robot * (n + 1),
        n_agent_outputs=1,
        n_agents=n,
        centralized=False,  # True with shared parameters = one team Q copied to every robot
        share_params=True,
        depth=2,
        num_cells=hidden,
        activation_class=nn.ReLU,
    )
    critic = TensorDictSequential(
        TensorDictModule(CriticInput(), in_keys=[OBS, ACTION], out_keys=[CRITIC_IN]),
        TensorDictModule(q_net, in_keys=[CRITIC_IN], out_keys=[Q_VALUE]),
    )
    noise = AdditiveGaussianModule(
        spec=action_spec,
        sigma_init=sigma,
        sigma_end=sigma_end,
        annealing_num_steps=max(frames // 2, 1),
        action_key=ACTION,
    )
    return actor, critic, TensorDictSequential(actor, noise)


def make_loss(
    actor: TensorDictModule, critic: TensorDictSequential, gamma: float, tau: float
) -> tuple[DDPGLoss, SoftUpdate]:
    """TorchRL's DDPG loss with target actor and critic, TD(0), and its Polyak update.

    Reward, Q and the done flags live in the robot group, shape (..., n, 1): ``set_keys``
    points the loss at them, so the TD target is per robot.
    """
    loss = DDPGLoss(actor_network=actor, value_network=critic, delay_actor=True, delay_value=True)
    loss.set_keys(
        state_action_value=Q_VALUE,
        reward=REWARD,
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau)


def make_collector(
    env: FlockingEnv, policy: TensorDictSequential, frames: int, frames_per_batch: int
) -> Collector:
    """One-process collector; finished worlds are reset through the env's ``_reset`` masks."""
    return Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=frames,
        auto_register_policy_transforms=True,  # torchrl >= 0.15's default, stated for 0.14
    )


def make_replay_buffer(capacity: int, batch_size: int) -> TensorDictReplayBuffer:
    """Uniform replay of whole world steps (every robot of a step together, as the critic
    needs the joint observation and action)."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity), sampler=RandomSampler(), batch_size=batch_size
    )


def as_policy(actor: TensorDictModule) -> Policy:
    """The trained actor, noise-free, as a flockzoo policy: obs (B, n, D) -> action (B, n, 2)."""
    net = actor.module

    def policy(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return net(obs.float()).to(obs.dtype)

    return policy


def evaluate(actor: TensorDictModule, episodes: int) -> dict[str, float]:
    """The actor, noise-free, on ``episodes`` of the task's *training* spawns: success, time
    to goal and contacts, for choosing which weights to keep (the scored spawns stay unseen)."""
    result = bench.run_task(
        TASK, lambda config, seed: as_policy(actor), episodes, (SELECT_SEED,), training_maps=1
    )
    summary = result.summary()
    keys = ("score", "success", "time_to_goal", "contacts_per_robot_min")
    return {f"eval_{k}": summary[k] for k in keys}


def rank(row: dict[str, float]) -> tuple[float, float, float]:
    """Higher is better: success, then a shorter time to goal (none: the slowest), then
    fewer contacts; ``flockzoo train``'s order for its best checkpoint."""
    time_to_goal = row["eval_time_to_goal"]
    return (
        row["eval_success"],
        -time_to_goal if math.isfinite(time_to_goal) else -math.inf,
        -row["eval_contacts_per_robot_min"],
    )


def report(name: str, row: dict[str, float]) -> None:
    """One ``key=value`` line of a benchmark row (JSON null read as NaN)."""
    values = (math.nan if row[k] is None else float(row[k]) for k in REPORT_KEYS)
    pairs = zip(REPORT_KEYS, values, strict=True)
    print(f"policy={name} " + " ".join(f"{k}={v:.4g}" for k, v in pairs))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=None, help="world steps of training")
    parser.add_argument("--num-envs", type=int, default=1, help="worlds stepped together")
    parser.add_argument("--frames-per-batch", type=int, default=50, help="frames per batch")
    parser.add_argument("--updates-per-frame", type=float, default=1.0, help="updates per frame")
    parser.add_argument("--warmup", type=int, default=100, help="frames before the first update")
    parser.add_argument("--hidden", type=int, default=256, help="hidden width of both nets")
    parser.add_argument("--batch-size", type=int, default=32, help="world steps per update")
    parser.add_argument("--lr", type=float, default=3e-4, help="Adam lr of both nets")
    parser.add_argument("--gamma", type=float, default=0.999, help="discount factor")
    parser.add_argument("--tau", type=float, default=0.005, help="Polyak factor of targets")
    parser.add_argument("--sigma", type=float, default=0.2, help="initial action noise")
    parser.add_argument("--sigma-end", type=float, default=0.05, help="final action noise")
    parser.add_argument(
        "--eval-every", type=int, default=None, help="frames between evaluations (0: none)"
    )
    parser.add_argument("--eval-episodes", type=int, default=None, help="episodes per one")
    parser.add_argument("--seed", type=int, default=0, help="seed of torch and the env")
    parser.add_argument("--tiny", action="store_true", help="200 frames, 1 scored episode")
    parser.add_argument("--out", default="runs/examples", help="folder for the actor weights")
    args = parser.parse_args(argv)
    args.frames = args.frames or (200 if args.tiny else 4_000)
    if args.eval_every is None:
        args.eval_every = 100 if args.tiny else 1000
    args.eval_episodes = args.eval_episodes or (1 if args.tiny else 8)
    return args


def train(
    args: argparse.Namespace,
    env: FlockingEnv,
    actor: TensorDictModule,
    critic: TensorDictSequential,
    explore: TensorDictSequential,
) -> list[dict[str, float]]:
    """The sota loop: collect a batch -> extend the buffer -> as many updates as frames ->
    Polyak step after each; every ``--eval-every`` frames a noise-free evaluation, and the
    actor ends with the best evaluated weights. Returns the logged rows (one per evaluation,
    or about every 1,000 frames without them, and the last).

    Updates start once ``--warmup`` frames are stored, as in ``flockzoo train``. Keeping the
    best weights is what ``flockzoo train`` does too (``checkpoints/best.pt``): DDPG's last
    actor is not always its best (measured: docs/other-libraries.md).
    """
    loss, target_update = make_loss(actor, critic, args.gamma, args.tau)
    collector = make_collector(env, explore, args.frames, args.frames_per_batch)
    buffer = make_replay_buffer(args.frames, args.batch_size)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=args.lr)
    optim_critic = torch.optim.Adam(loss.value_network_params.values(True, True), lr=args.lr)
    noise = explore[-1]

    rows: list[dict[str, float]] = []
    frames, updates, owed = 0, 0, 0.0
    last: dict[str, float] = {}
    best: tuple[tuple[float, float, float], dict[str, torch.Tensor]] | None = None
    log_every = args.eval_every or 1000
    bar = tqdm(total=args.frames, unit="frame", mininterval=2.0)
    for batch in collector:  # (num_envs, T) world steps, the robots in the group
        batch = batch.reshape(-1)
        buffer.extend(batch)
        frames += batch.numel()
        noise.step(batch.numel())
        if len(buffer) >= args.warmup:
            owed += batch.numel() * args.updates_per_frame
            while owed >= 1.0:
                owed -= 1.0
                out = loss(buffer.sample())
                # Both backward passes before either step: the actor's loss goes through the
                # critic's current weights, which an earlier critic step would change.
                optim_critic.zero_grad()
                optim_actor.zero_grad()
                out["loss_value"].backward()
                out["loss_actor"].backward()  # DDPGLoss detaches the critic: actor grads only
                optim_critic.step()
                optim_actor.step()
                target_update.step()
                updates += 1
            last = {
                "q_value": out["pred_value"].mean().item(),
                "critic_loss": out["loss_value"].item(),
                "actor_loss": out["loss_actor"].item(),
            }
        row = {
            "frames": float(frames),
            "updates": float(updates),
            "reward": batch.get(("next", *REWARD)).mean().item(),  # per robot and step
            "arrived": float(batch.get(("next", "terminated")).sum().item()),
            **last,
        }
        bar.update(batch.numel())
        bar.set_postfix({k: f"{v:.3g}" for k, v in row.items() if k not in ("frames", "updates")})
        if frames % log_every < batch.numel() or frames >= args.frames:
            if args.eval_every and updates:
                row.update(evaluate(actor, args.eval_episodes))
                if best is None or rank(row) > best[0]:
                    state = {k: v.detach().clone() for k, v in actor.module.state_dict().items()}
                    best = (rank(row), state)
                    row["best"] = 1.0
            rows.append(row)
            tqdm.write(" ".join(f"{k}={v:.4g}" for k, v in row.items()))
    bar.close()
    collector.shutdown()
    if best is not None:
        actor.module.load_state_dict(best[1])
        chosen = next(r for r in reversed(rows) if r.get("best"))
        tqdm.write(f"kept the actor of frames={chosen['frames']:.0f} (best evaluation)")
    return rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)  # 256-wide MLPs, batch 32: more threads only contend

    env = make_env(args.num_envs, args.seed, max_cycles=50 if args.tiny else None)
    actor, critic, explore = make_model(env, args.hidden, args.sigma, args.sigma_end, args.frames)
    started = time.perf_counter()
    train(args, env, actor, critic, explore)
    print(f"train_wall_s={time.perf_counter() - started:.1f}")

    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.save(actor.module.state_dict(), out_dir / "torchrl_ddpg_actor.pt")
    print(f"wrote {out_dir / 'torchrl_ddpg_actor.pt'}")

    # the references' scored episodes (8 x 2 seeds); --tiny scores one episode only
    episodes_per_seed, seeds = (1, (0,)) if args.tiny else (8, (0, 1))
    scores = bench.score(as_policy(actor), [TASK], episodes=episodes_per_seed, seeds=seeds)
    report("torchrl_ddpg", scores.table()[0])
    references = bench.reference_rows(TASK)
    for name in REFERENCES:
        report(name, references[name])
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
