"""Stable-Baselines3 PPO through SuperSuit on flockzoo's PettingZoo env, scored by the benchmark.

What it shows: the combination of SuperSuit and SB3 that works on flockzoo's ``ParallelEnv``
(``flockzoo.parallel_env``, flock_v1) with pettingzoo 1.28 and gymnasium 1.x, and one PPO
policy shared by every robot:

* ``supersuit.pettingzoo_env_to_vec_env_v1`` makes the n robots of one world n rows of a
  vector env (all robots act, terminate and truncate together, so no ``black_death``);
* ``supersuit.concat_vec_envs_v1(..., num_cpus=0, base_class="gymnasium")`` stacks several
  worlds in this process. ``num_cpus > 1`` starts worker processes that SB3's first error
  leaves blocked, so the script then hangs at exit instead of failing; a world steps in about
  0.3 ms, far less than PPO's update, so the workers would buy nothing here;
* :class:`SeededVecEnv` is SuperSuit's SB3 wrapper (what ``base_class="stable_baselines3"``
  returns) with the thin fix it needs: ``PPO(seed=...)`` calls ``env.seed``, which the
  wrapper forwards to a gymnasium 1.x vector env that has none (``AttributeError:
  'ConcatVecEnv' object has no attribute 'seed'``); it also marks truncations as
  ``TimeLimit.truncated``, so SB3 bootstraps the value of a cut-off episode instead of
  treating the time limit as the end of the world;
* ``VecMonitor`` records episode returns and lengths for SB3's log.

Training runs on the benchmark's ``open`` task (its env options, 9 robots, 1000 steps), with
one training choice added: ``per_agent_reward=True`` pays each robot for its own alignment,
progress and contacts, since under the default team reward a robot's action moves its reward
by 1/n of its effect. The trained policy is then scored deterministically by
:func:`flockzoo.bench.score` on the task's held-out spawns (8 episodes x 2 seeds: the episodes
of the shipped references, printed beside it), so success and time to goal compare with
``flockzoo bench --policy boids --tasks open``.

Install (docs/other-libraries.md)::

    pip install -e ".[sb3]"          # from a source checkout
    pip install "flockzoo[sb3]"      # from the package

Run it::

    python examples/sb3_ppo.py --out runs/examples                       # 1M timesteps
    python examples/sb3_ppo.py --tiny --out /tmp/ex                      # seconds

A timestep is one robot's step (one row), so 1M timesteps are about 111,000 steps of a
9-robot world. Writes ``sb3_ppo.zip`` (SB3's own save file) into ``--out``; the last lines
printed are ``key=value`` summaries, ``policy=ppo`` first, then the references.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import supersuit as ss
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

import flockzoo
from flockzoo import bench
from flockzoo.policy import Policy

TASK = "open"
"""The benchmark task trained on and scored on."""

TRAIN_OPTIONS = {"per_agent_reward": True}
"""Options added to the task's for training only (scoring uses the task as it is)."""

REFERENCES = ("boids", "field", "zero")
"""Shipped references printed beside the result (the same scored episodes)."""


class SeededVecEnv(SB3VecEnvWrapper):
    """SuperSuit's SB3 wrapper with the seeding and truncation SB3 expects.

    ``seed(s)`` stores s for the next ``reset`` (SB3's own VecEnv contract since gym 0.26),
    which resets world i with seed s + i; later resets, SuperSuit's automatic ones, go on
    with each world's generators. ``TimeLimit.truncated`` tells SB3 a done row was cut off
    by ``max_cycles``, not finished.
    """

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self._next_seed: int | None = None

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._next_seed = seed
        return [seed] * self.num_envs

    def reset(self, seed: int | None = None, options: dict | None = None) -> np.ndarray:
        if seed is not None:
            self._next_seed = seed
        observations, self.reset_infos = self.venv.reset(seed=self._next_seed, options=options)
        self._next_seed = None
        return observations

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """Every row's `attr_name` (the stacked worlds share it): SuperSuit asks the gymnasium
        vector env, which has no `get_attr`, so SB3 warned that `render_mode` is undefined."""
        return [getattr(self.venv, attr_name)] * self.num_envs

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        observations, rewards, terminations, truncations, infos = self.venv.step_wait()
        for info, terminated, truncated in zip(infos, terminations, truncations, strict=True):
            info["TimeLimit.truncated"] = bool(truncated and not terminated)
        return observations, rewards, (terminations | truncations).astype(bool), infos


def make_vec_env(worlds: int) -> VecEnv:
    """`worlds` copies of the task's ParallelEnv -> one SB3 VecEnv of worlds x n robot rows."""
    env = flockzoo.parallel_env(**bench.get_task(TASK).env_kwargs(), **TRAIN_OPTIONS)
    robots = ss.pettingzoo_env_to_vec_env_v1(env)
    stacked = ss.concat_vec_envs_v1(robots, worlds, num_cpus=0, base_class="gymnasium")
    return VecMonitor(SeededVecEnv(stacked))


def make_model(env: VecEnv, args: argparse.Namespace) -> PPO:
    """PPO with one MLP policy and value net for every robot (each robot is a row)."""
    return PPO(
        "MlpPolicy",
        env,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        policy_kwargs={"net_arch": [64, 64]},
        seed=args.seed,
        device="cpu",
        verbose=0 if args.tiny else 1,  # 1: SB3's table of episode return per rollout
    )


def as_policy(model: PPO) -> Policy:
    """The trained actor as a flockzoo policy: obs (B, n, D) -> mean action (B, n, 2)."""

    def policy(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        b, n, d = obs.shape
        action, _ = model.predict(obs.reshape(b * n, d).cpu().numpy(), deterministic=True)
        return torch.as_tensor(action, dtype=obs.dtype).reshape(b, n, -1)

    return policy


def report(name: str, row: dict[str, float]) -> None:
    keys = ("score", "success", "time_to_goal", "time_bound", "contacts_per_robot_min")
    values = (math.nan if row[k] is None else float(row[k]) for k in keys)  # JSON null: NaN
    print(f"policy={name} " + " ".join(f"{k}={v:.4g}" for k, v in zip(keys, values, strict=True)))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=None, help="robot steps to train")
    parser.add_argument("--worlds", type=int, default=4, help="worlds stepped side by side")
    parser.add_argument("--n-steps", type=int, default=256, help="steps per world per rollout")
    parser.add_argument("--batch-size", type=int, default=576, help="PPO minibatch (rows)")
    parser.add_argument("--seed", type=int, default=0, help="PPO, torch and env seed")
    parser.add_argument("--tiny", action="store_true", help="a few hundred steps, 1 episode")
    parser.add_argument("--out", default="runs/examples", help="folder for sb3_ppo.zip")
    args = parser.parse_args(argv)
    if args.tiny:
        args.worlds, args.n_steps, args.batch_size = 1, 32, 96
    args.timesteps = args.timesteps or (2 * 32 * 9 if args.tiny else 1_000_000)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)  # 64-unit MLPs: extra threads only contend (9x slower on 2 cores)
    env = make_vec_env(args.worlds)
    model = make_model(env, args)
    started = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    episodes = [info["r"] for info in model.ep_info_buffer]
    print(
        f"trained timesteps={model.num_timesteps} train_wall_s={time.perf_counter() - started:.1f}"
        f" last_episode_returns={np.mean(episodes) if episodes else float('nan'):.2f}"
    )
    env.close()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "sb3_ppo.zip")

    # the references' scored episodes (8 x 2 seeds); --tiny scores one episode only
    episodes_per_seed, seeds = (1, (0,)) if args.tiny else (8, (0, 1))
    scores = bench.score(as_policy(model), [TASK], episodes=episodes_per_seed, seeds=seeds)
    report("ppo", scores.table()[0])
    references = bench.reference_rows(TASK)
    for name in REFERENCES:
        report(name, references[name])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
