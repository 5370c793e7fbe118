"""CleanRL-style PPO in plain torch on flockzoo's PettingZoo env, scored by the benchmark.

What it shows: the whole algorithm in one file, on ``flockzoo.parallel_env`` (flock_v1)
without SB3 or SuperSuit. One actor and one critic are shared by every robot: the n robots
of each of ``--worlds`` worlds are rows of one batch (:class:`RobotRows`), as CleanRL's
``ppo_continuous_action.py`` treats the envs of a vector env. The details that matter are
written out:

* the Gaussian policy samples unbounded actions; the env gets them clipped to [-1, 1] and
  the log-probabilities are of the unclipped sample (CleanRL's ``ClipAction``);
* a truncated episode (``max_cycles``) is not the end of the world: its last reward gets
  ``gamma * V(final observation)`` added before GAE cuts the trace there;
* advantages are normalized per minibatch; the policy loss is clipped, the value loss not;
  the learning rate anneals linearly to 0; gradients are clipped at ``max_grad_norm``.

Training runs on the benchmark's ``open`` task (its env options, 9 robots, 1000 steps) with
``per_agent_reward=True`` added (each robot paid for its own alignment, progress and
contacts: under the team reward a robot's action moves its reward by 1/n of its effect). The
trained actor's mean action is then scored by :func:`flockzoo.bench.score` on the task's
held-out spawns (8 episodes x 2 seeds, the episodes of the shipped references printed beside
it), the numbers ``flockzoo bench --policy boids --tasks open`` reports.

Nothing beyond flockzoo's base install and the benchmark's statistics (rliable)::

    pip install -e ".[bench-stats]"          # from a source checkout
    pip install "flockzoo[bench-stats]"      # from the package

Run it::

    python examples/cleanrl_ppo.py --out runs/examples                  # 1M timesteps
    python examples/cleanrl_ppo.py --tiny --out /tmp/ex                 # seconds

A timestep is one robot's step (one row). Writes ``cleanrl_ppo.pt`` (the agent's state dict,
loadable with ``torch.load(..., weights_only=True)``) into ``--out``; the last lines printed
are ``key=value`` summaries, ``policy=ppo`` first, then the references.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import tyro
from torch import nn
from torch.distributions import Normal

import flockzoo
from flockzoo import bench
from flockzoo.policy import Policy

TASK = "open"
"""The benchmark task trained on and scored on."""

TRAIN_OPTIONS = {"per_agent_reward": True}
"""Options added to the task's for training only (scoring uses the task as it is)."""

REFERENCES = ("boids", "field", "zero")
"""Shipped references printed beside the result (the same scored episodes)."""


@dataclass(frozen=True)
class Args:
    """PPO on flockzoo's open task, one policy shared by every robot."""

    timesteps: int = 1_000_000
    """robot steps to train (a world step of 9 robots is 9)"""
    worlds: int = 4
    """worlds stepped side by side (rows per step: worlds x robots)"""
    num_steps: int = 256
    """steps per world per rollout"""
    num_minibatches: int = 16
    """minibatches per epoch"""
    update_epochs: int = 10
    """passes over each rollout"""
    learning_rate: float = 3e-4
    """Adam step size at the start (annealed linearly to 0)"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_coef: float = 0.2
    """policy ratio clip"""
    ent_coef: float = 0.0
    """entropy bonus"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient norm clip"""
    seed: int = 0
    """torch seed and the first world's reset seed (world i: seed + i)"""
    tiny: bool = False
    """two short rollouts on one world and one scored episode: seconds"""
    out: str = "runs/examples"
    """folder for cleanrl_ppo.pt"""


class RobotRows:
    """`worlds` ParallelEnvs of the task as one batch of worlds x n robot rows.

    The PettingZoo loop, stacked: actions (rows, 2) are dealt to the robots, and each world
    starts a new episode as soon as its robots are done (they end together in flock_v1).
    """

    def __init__(self, worlds: int, seed: int) -> None:
        kwargs = {**bench.get_task(TASK).env_kwargs(), **TRAIN_OPTIONS}
        self.envs = [flockzoo.parallel_env(**kwargs) for _ in range(worlds)]
        self.agents = self.envs[0].possible_agents
        first = [env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)]
        self.obs = np.concatenate([self._rows(obs) for obs in first])
        self.rows = len(self.obs)
        self.obs_dim = self.obs.shape[1]

    def _rows(self, per_agent: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([per_agent[a] for a in self.agents])  # (n, D)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        """actions (rows, 2) -> next obs, reward, terminated, truncated, final obs (rows, .)."""
        n = len(self.agents)
        out: list[list[np.ndarray]] = [[], [], [], [], []]
        for w, env in enumerate(self.envs):
            act = {a: actions[w * n + i] for i, a in enumerate(self.agents)}
            obs, rewards, terms, truncs, _ = env.step(act)
            final = self._rows(obs)
            nxt = self._rows(env.reset()[0]) if not env.agents else final
            for column, value in zip(
                out,
                (nxt, self._rows(rewards), self._rows(terms), self._rows(truncs), final),
                strict=True,
            ):
                column.append(value)
        self.obs, reward, term, trunc, final = (np.concatenate(c) for c in out)
        return self.obs, reward.astype(np.float32), term, trunc, final


def layer_init(layer: nn.Linear, std: float = math.sqrt(2), bias: float = 0.0) -> nn.Linear:
    """CleanRL's orthogonal initialization."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


class Agent(nn.Module):
    """Actor (Gaussian, state-independent log std) and critic, both on one robot's observation."""

    def __init__(self, obs_dim: int, act_dim: int = 2, hidden: int = 64) -> None:
        super().__init__()

        def mlp(out: int, std: float) -> nn.Sequential:
            return nn.Sequential(
                layer_init(nn.Linear(obs_dim, hidden)),
                nn.Tanh(),
                layer_init(nn.Linear(hidden, hidden)),
                nn.Tanh(),
                layer_init(nn.Linear(hidden, out), std=std),
            )

        self.critic = mlp(1, 1.0)
        self.actor_mean = mlp(act_dim, 0.01)
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """(rows, D) -> (rows,)."""
        return self.critic(obs).squeeze(-1)

    def act(
        self, obs: torch.Tensor, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(rows, D) -> sampled (or given) action (rows, 2), its log-prob, entropy, value."""
        mean = self.actor_mean(obs)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(-1), dist.entropy().sum(-1), self.value(obs)


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    next_value: torch.Tensor,
    next_done: torch.Tensor,
    args: Args,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns (T, rows); dones[t] marks obs t as an episode's first."""
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(len(rewards))):
        if t == len(rewards) - 1:
            alive, following = 1.0 - next_done, next_value
        else:
            alive, following = 1.0 - dones[t + 1], values[t + 1]
        delta = rewards[t] + args.gamma * following * alive - values[t]
        last = delta + args.gamma * args.gae_lambda * alive * last
        advantages[t] = last
    return advantages, advantages + values


def update(
    agent: Agent, optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor], args: Args
) -> dict[str, float]:
    """PPO's clipped-surrogate epochs over one flattened rollout."""
    size = len(batch["obs"])
    minibatch = size // args.num_minibatches
    for _ in range(args.update_epochs):
        order = torch.randperm(size)
        for start in range(0, size, minibatch):
            idx = order[start : start + minibatch]
            _, logprob, entropy, value = agent.act(batch["obs"][idx], batch["actions"][idx])
            ratio = (logprob - batch["logprobs"][idx]).exp()
            adv = batch["advantages"][idx]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            clipped = ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
            policy_loss = torch.max(-adv * ratio, -adv * clipped).mean()
            value_loss = 0.5 * ((value - batch["returns"][idx]) ** 2).mean()
            loss = policy_loss - args.ent_coef * entropy.mean() + args.vf_coef * value_loss
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
            optimizer.step()
    return {"policy_loss": policy_loss.item(), "value_loss": value_loss.item()}


def train(args: Args) -> Agent:
    """Collect a rollout -> GAE -> PPO epochs, until `timesteps` robot steps."""
    env = RobotRows(args.worlds, args.seed)
    agent = Agent(env.obs_dim)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    shape = (args.num_steps, env.rows)
    rollout = {k: torch.zeros(shape) for k in ("logprobs", "rewards", "dones", "values")}
    obs_buf, act_buf = torch.zeros((*shape, env.obs_dim)), torch.zeros((*shape, 2))
    next_obs, next_done = torch.as_tensor(env.obs), torch.zeros(env.rows)
    iterations = max(1, args.timesteps // (args.num_steps * env.rows))
    episode_return, finished = torch.zeros(env.rows), []
    for iteration in range(iterations):
        for group in optimizer.param_groups:  # linear annealing to 0
            group["lr"] = args.learning_rate * (1.0 - iteration / iterations)
        for t in range(args.num_steps):
            obs_buf[t], rollout["dones"][t] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.act(next_obs)
            act_buf[t], rollout["logprobs"][t], rollout["values"][t] = action, logprob, value
            obs, reward, term, trunc, final = env.step(action.clamp(-1, 1).numpy())
            reward_t = torch.as_tensor(reward)
            episode_return += reward_t
            truncated = torch.as_tensor(trunc & ~term)
            if truncated.any():  # bootstrap the cut-off episodes from their final observation
                with torch.no_grad():
                    tail = agent.value(torch.as_tensor(final[truncated.numpy()]))
                reward_t[truncated] += args.gamma * tail
            rollout["rewards"][t] = reward_t
            done = torch.as_tensor(term | trunc).float()
            finished += episode_return[done.bool()].tolist()
            episode_return *= 1.0 - done
            next_obs, next_done = torch.as_tensor(obs), done
        with torch.no_grad():
            next_value = agent.value(next_obs)
        advantages, returns = gae(
            rollout["rewards"], rollout["values"], rollout["dones"], next_value, next_done, args
        )
        batch = {
            "obs": obs_buf.flatten(0, 1),
            "actions": act_buf.flatten(0, 1),
            "logprobs": rollout["logprobs"].flatten(),
            "advantages": advantages.flatten(),
            "returns": returns.flatten(),
        }
        losses = update(agent, optimizer, batch, args)
        recent = np.mean(finished[-9 * args.worlds :]) if finished else math.nan
        print(
            f"iteration={iteration + 1}/{iterations} "
            f"timesteps={(iteration + 1) * args.num_steps * env.rows} "
            f"episode_return={recent:.2f} value_loss={losses['value_loss']:.4f} "
            f"std={float(agent.actor_logstd.exp().mean()):.3f}",
            flush=True,
        )
    return agent


def as_policy(agent: Agent) -> Policy:
    """The trained actor's mean action as a flockzoo policy: obs (B, n, D) -> (B, n, 2)."""

    def policy(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return agent.actor_mean(obs.float()).clamp(-1, 1).to(obs.dtype)

    return policy


def report(name: str, row: dict[str, float]) -> None:
    keys = ("score", "success", "time_to_goal", "time_bound", "contacts_per_robot_min")
    values = (math.nan if row[k] is None else float(row[k]) for k in keys)  # JSON null: NaN
    print(f"policy={name} " + " ".join(f"{k}={v:.4g}" for k, v in zip(keys, values, strict=True)))


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    if args.tiny:
        args = replace(args, timesteps=2 * 32 * 9, worlds=1, num_steps=32, num_minibatches=4)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)  # 64-unit MLPs: extra threads only contend on a small machine
    started = time.perf_counter()
    agent = train(args)
    print(f"train_wall_s={time.perf_counter() - started:.1f}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.save(agent.state_dict(), out / "cleanrl_ppo.pt")

    # the references' scored episodes (8 x 2 seeds); --tiny scores one episode only
    episodes_per_seed, seeds = (1, (0,)) if args.tiny else (8, (0, 1))
    scores = bench.score(as_policy(agent), [TASK], episodes=episodes_per_seed, seeds=seeds)
    report("ppo", scores.table()[0])
    references = bench.reference_rows(TASK)
    for name in REFERENCES:
        report(name, references[name])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
