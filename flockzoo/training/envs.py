"""The env of a training run: `make_env`, shared by the builders and the Ray collectors.

A leaf of the training package (it imports neither `flockzoo.training.builders` nor
[`flockzoo.training.distributed`][flockzoo.training.distributed]), so both can import it at module
level. Worker k's env uses `seed_offset = worker_seed_offset(k)` (`flockzoo.training.config`).
"""

from __future__ import annotations

from flockzoo.envs.torchrl import FlockingEnv
from flockzoo.training.config import TrainConfig


def make_env(config: TrainConfig, seed_offset: int = 0) -> FlockingEnv:
    """The batched TorchRL env of a run (`num_envs` worlds).

    Its arrival bonus is off (`reward_goal = 0`): the trainer values reaching the goal with
    the discounted absorbing value instead (`flockzoo.training.builders.team_transitions`),
    so the collected and logged rewards are the per-step rewards."""
    env = FlockingEnv(
        num_envs=config.num_envs,
        n_agents=config.agents,
        scenario=config.scenario,
        max_cycles=config.max_cycles,
        device=config.device,
        seed=config.seed + seed_offset,
        **{**config.flock_options(), "reward_goal": 0.0},
    )
    env.set_seed(config.seed + seed_offset)
    return env
