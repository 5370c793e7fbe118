"""AgileRL's MADDPG trains on the flockzoo PettingZoo env; the learned flock is then evaluated.

What it shows: flockzoo's ``ParallelEnv`` dropped into another MARL library as it is. AgileRL
(2.58) builds one MADDPG agent from the env's spaces and agent ids (the ``robot_<i>`` ids make
the robots one homogeneous group), its ``get_action`` / ``learn`` calls drive a plain
PettingZoo loop, and its ``ReplayBuffer`` stores the per-robot transitions. The trained
actors are then run deterministically through :func:`flockzoo.evaluation.evaluate`, beside the
wild-motion baseline (zero action) on the same seeds, so the printout says what the training
bought in success, time to goal and contacts, not only in reward.

AgileRL pins ``tensordict==0.13``, older than flockzoo's ``train`` extra (TorchRL needs
tensordict >= 0.14), so it gets its own virtual environment with flockzoo's base install
(docs/getting-started.md, "AgileRL")::

    python -m venv .venv-agilerl && source .venv-agilerl/bin/activate
    pip install torch==2.13.0 && pip install agilerl==2.58.0 -e .

Run it::

    python examples/agilerl_maddpg.py --out runs/examples             # 9 robots, 20k steps
    python examples/agilerl_maddpg.py --tiny --out /tmp/ex            # a few hundred steps

The tiny run only proves the wiring (a few hundred updates learn little). The last two lines
printed are ``key=value`` summaries of the evaluation, ``policy=maddpg`` then
``policy=wild_motion``; the agent is saved as ``agilerl_maddpg.pt`` (AgileRL's checkpoint).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from agilerl.algorithms import MADDPG
from agilerl.components.data import MultiAgentTransition, transition_to_tensordict
from agilerl.components.replay_buffer import ReplayBuffer

import flockzoo
from flockzoo.evaluation import evaluate

REWARD_SCALE = 1 / 200
"""Rewards go into the buffer times this: the per-step reward is capped at R_max = 200, and a
critic regressing returns of ~200 / (1 - gamma) learns slowly at Adam's step sizes."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=9, help="robots in the flock")
    parser.add_argument("--scenario", default="open", help="registered name or GeoJSON file")
    parser.add_argument("--max-cycles", type=int, default=None, help="steps per episode")
    parser.add_argument("--steps", type=int, default=None, help="environment steps to train")
    parser.add_argument("--batch-size", type=int, default=64, help="MADDPG batch size")
    parser.add_argument("--learn-step", type=int, default=5, help="env steps per update")
    parser.add_argument("--episodes", type=int, default=None, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0, help="torch seed and first reset seed")
    parser.add_argument("--tiny", action="store_true", help="a few hundred steps: seconds")
    parser.add_argument("--out", default="runs/examples", help="folder for agilerl_maddpg.pt")
    args = parser.parse_args(argv)
    args.max_cycles = args.max_cycles or (100 if args.tiny else 1000)
    args.steps = args.steps or (300 if args.tiny else 20_000)
    args.episodes = args.episodes or (2 if args.tiny else 8)
    return args


def batched(values: dict, dtype=np.float32) -> dict[str, np.ndarray]:
    """PettingZoo's per-agent values with the leading batch dim (1, ...) AgileRL expects."""
    return {agent: np.asarray(v, dtype=dtype)[None] for agent, v in values.items()}


def train(args: argparse.Namespace) -> MADDPG:
    """The MADDPG loop of AgileRL's ``train_multi_agent_off_policy``, without evolution."""
    env = flockzoo.parallel_env(
        n_agents=args.agents, scenario=args.scenario, max_cycles=args.max_cycles
    )
    agents = env.possible_agents
    agent = MADDPG(
        observation_spaces=[env.observation_space(a) for a in agents],
        action_spaces=[env.action_space(a) for a in agents],
        agent_ids=agents,
        O_U_noise=False,  # Gaussian exploration noise, as flockzoo's own DDPG
        expl_noise=0.1,
        batch_size=args.batch_size,
        lr_actor=3e-4,  # the paper's Adam step size for both networks
        lr_critic=3e-4,
        learn_step=args.learn_step,
        gamma=0.95,
        tau=0.01,
    )
    memory = ReplayBuffer(max_size=100_000)
    agent.set_training_mode(True)
    obs, infos = env.reset(seed=args.seed)
    episode, episode_return, updates = 0, 0.0, 0
    for step in range(args.steps):
        actions, raw_actions = agent.get_action(batched(obs), infos=infos)
        env_actions = {a: actions[a][0] for a in env.agents}
        next_obs, rewards, terminations, _, infos = env.step(env_actions)
        transition = MultiAgentTransition(
            obs=batched(obs),
            action=raw_actions,
            reward={a: np.array([r * REWARD_SCALE], np.float32) for a, r in rewards.items()},
            next_obs=batched(next_obs),  # the true last observation, also on truncation
            done=batched(terminations),  # truncation is not a terminal state: it bootstraps
        )
        td = transition_to_tensordict(transition)
        td.batch_size = torch.Size([1])
        memory.add(td)
        episode_return += float(np.mean(list(rewards.values())))  # team reward, summed
        if step % args.learn_step == 0 and len(memory) >= args.batch_size:
            agent.learn(memory.sample(args.batch_size))
            updates += 1
        obs = next_obs
        if not env.agents:  # every robot terminated or was truncated
            episode += 1
            print(f"episode={episode} steps={step + 1} episode_return={episode_return:.1f}")
            obs, infos = env.reset(seed=args.seed + episode)
            episode_return = 0.0
            agent.reset_action_noise([0])
    print(f"trained steps={args.steps} updates={updates}")
    return agent


def as_policy(agent: MADDPG):
    """The trained actors as a flockzoo policy: obs (B, n, D) -> actions (B, n, 2)."""
    agent.set_training_mode(False)  # no exploration noise

    def policy(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        per_robot = {a: obs[:, i].cpu().numpy() for i, a in enumerate(agent.agent_ids)}
        actions, _ = agent.get_action(per_robot)
        stacked = np.stack([actions[a] for a in agent.agent_ids], axis=1)
        return torch.as_tensor(stacked, dtype=obs.dtype, device=obs.device)

    return policy


def report(name: str, summary: dict[str, float]) -> None:
    keys = ("success_rate", "navigation_time", "reward", "alignment", "polarization")
    keys += ("collisions_per_robot_minute",)
    print(f"policy={name} " + " ".join(f"{k}={summary[k]:.4g}" for k in keys))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    started = time.perf_counter()
    agent = train(args)
    print(f"train_wall_s={time.perf_counter() - started:.1f}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    agent.save_checkpoint(str(out / "agilerl_maddpg.pt"))

    env_args = {"n_agents": args.agents, "scenario": args.scenario, "max_cycles": args.max_cycles}
    trained = evaluate(as_policy(agent), episodes=args.episodes, seed=1000, **env_args)

    def wild_motion(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return torch.zeros(*obs.shape[:-1], 2, dtype=obs.dtype)

    baseline = evaluate(wild_motion, episodes=args.episodes, seed=1000, **env_args)
    report("maddpg", trained.summary())
    report("wild_motion", baseline.summary())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
