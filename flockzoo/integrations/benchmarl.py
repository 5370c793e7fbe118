"""flockzoo as a BenchMARL task: `FlockzooTask.FLOCKING`.

BenchMARL (https://github.com/facebookresearch/BenchMARL) runs its algorithms on a task through
two objects: a `benchmarl.environments.Task` enum member that names it and a
`benchmarl.environments.TaskClass` that builds the env and tells the algorithms its specs.
This module provides both for flockzoo's native batched TorchRL env
([`flockzoo.envs.torchrl.FlockingEnv`][flockzoo.envs.torchrl.FlockingEnv]), so every
continuous-action BenchMARL algorithm (MADDPG, IDDPG, MAPPO, IPPO, MASAC, ISAC) runs on flockzoo
with BenchMARL's own runner:

```python
from flockzoo.integrations.benchmarl import FlockzooTask   # first: before any benchmarl
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig

task = FlockzooTask.FLOCKING.get_task({"n_agents": 9, "scenario": "open"})
Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
           model_config=MlpConfig.get_from_yaml(), seed=0,
           config=ExperimentConfig.get_from_yaml()).run()
```

What BenchMARL sees (group `"robot"`, agents `robot_0 ... robot_{n-1}`):

| BenchMARL asks for | flockzoo gives | why |
|---|---|---|
| observation spec | `("robot", "observation")` (n, D) | the robots' local observations |
| action spec | `("robot", "action")` (n, 2) | in [-1, 1], continuous only |
| state spec | `"state"` (k * k * C,) | centralized critics; flat for the MLP critics (`state`) |
| reward | `("robot", "reward")` (n, 1) | (r - reward_offset) * reward_scale |
| done flags | root and `("robot", ...)` | the losses read the group's flags |
| max steps | `max_cycles` | the evaluation rollout length |

The flock metrics (`("info", <metric>)` at the root) are not part of any spec; BenchMARL logs
them as `collection/info/<metric>`, and
[`FlockzooClass.log_info`][flockzoo.integrations.benchmarl.FlockzooClass.log_info] adds
`collection/success_rate` (finished episodes that reached the goal).

Task configuration: [`FlockzooTaskConfig`][flockzoo.integrations.benchmarl.FlockzooTaskConfig] (a
dataclass; its defaults are the config of `FlockzooTask.FLOCKING`, so loading the default config
never yields `None` or a partial dict, and an unknown key raises `TypeError`).

Compatibility: BenchMARL 1.5.2, the newest release, pins `torchrl<0.12` and imports
`torchrl.collectors.SyncDataCollector`, which torchrl 0.14 renamed to `Collector`. flockzoo
needs torchrl >= 0.14, so BenchMARL is installed with `pip install --no-deps benchmarl==1.5.2`
and this module, before importing BenchMARL, adds the old name as an alias of the new class
when torchrl lacks it (`_install_torchrl_compat`; docs/benchmarl.md says why and what was
checked). Import this module before `benchmarl` for that reason.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from flockzoo._extras import install_command, missing_train_extra

try:
    import torchrl.collectors
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Composite
    from torchrl.envs import EnvBase, FlattenObservation, RewardScaling, Transform
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.integrations.benchmarl", error) from error

from flockzoo.config import FlockConfig
from flockzoo.envs.torchrl import GROUP, FlockingEnv
from flockzoo.training.config import arrival_value

INSTALL_HINT = (
    f"flockzoo.integrations.benchmarl needs BenchMARL: {install_command('benchmarl')} && "
    "pip install --no-deps benchmarl==1.5.2 (why --no-deps: docs/benchmarl.md)"
)


def _install_torchrl_compat() -> None:
    """Give torchrl >= 0.14 the collector name BenchMARL 1.5.2 imports, if it lacks it.

    BenchMARL's experiment module does `from torchrl.collectors import SyncDataCollector`;
    torchrl 0.14 renamed that class `Collector` (same constructor for the arguments BenchMARL
    passes: env factory, policy, device, storing_device, frames_per_batch, total_frames,
    init_random_frames). The alias is only added when the old name is missing, so with a
    torchrl that still has it nothing changes.
    """
    if not hasattr(torchrl.collectors, "SyncDataCollector"):
        torchrl.collectors.SyncDataCollector = torchrl.collectors.Collector


_install_torchrl_compat()

try:
    import yaml
    from benchmarl.algorithms import (
        IddpgConfig,
        IppoConfig,
        IsacConfig,
        MaddpgConfig,
        MappoConfig,
        MasacConfig,
    )
    from benchmarl.algorithms.common import AlgorithmConfig
    from benchmarl.environments import Task, TaskClass
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
except ImportError as err:  # pragma: no cover - exercised only without benchmarl
    raise ImportError(f"{INSTALL_HINT} ({err})") from err

STATE_MODES = ("flat", "grid", "none")
ARRIVAL_MODES = ("value", "raw")

ALGORITHMS: dict[str, type[AlgorithmConfig]] = {
    "maddpg": MaddpgConfig,
    "iddpg": IddpgConfig,
    "mappo": MappoConfig,
    "ippo": IppoConfig,
    "masac": MasacConfig,
    "isac": IsacConfig,
}
"""BenchMARL's continuous-action algorithms by lower-case name (flockzoo actions are continuous)."""


@dataclass
class FlockzooTaskConfig:
    """The configuration of a flockzoo BenchMARL task; the defaults are `FLOCKING`'s."""

    n_agents: int = 9
    """Robots per world (the BenchMARL group `"robot"` has this many agents)."""
    scenario: str = "open"
    """Registered scenario name (`flockzoo.scenarios.names()`) or a GeoJSON file."""
    max_cycles: int = 1000
    """Episode length before truncation; also BenchMARL's evaluation rollout length."""
    scenario_seed: int = 0
    """Seed of the scenario's geometry (random obstacles)."""
    state: str = "flat"
    """Global state for centralized critics: "flat" (the k x k x C grid flattened, what
    BenchMARL's MLP critics take), "grid" (the grid as is, for a CNN critic) or "none" (no
    state: centralized critics see all robots' observations instead)."""
    reward_offset: float = 0.0
    """Subtracted from the reward before learning. flock_v1's reward is learning-ready as it
    comes (0, as `flockzoo train`); flock_v0 tasks used its R0, 100."""
    reward_scale: float = 1.0
    """Multiplies the centred reward (flock_v1: 1; flock_v0 tasks used 1 / (R_max - R0)).
    BenchMARL's logged returns are of this learning reward."""
    arrival: str = "value"
    """How reaching the goal is paid in the learning reward (flock_v0 only: flock_v1's
    per-step cost ends at the goal and needs nothing added). "value" (default, as `flockzoo
    train`): the env's raw arrival bonus is off (reward_goal = 0) and the step that reaches the
    goal, which ends the episode and so is not bootstrapped, adds gamma / (1 - gamma) x (R_max -
    reward_offset) x reward_scale, the discounted value of staying at the reward cap forever.
    "raw": the env's own arrival bonus (R_max per step saved), which after the scaling is one
    reward of up to several hundred, a spike critics fit badly."""
    gamma: float = 0.99
    """Discount the flock_v0 arrival value is computed for: set it to the algorithm's gamma."""
    env_options: dict[str, Any] = field(default_factory=dict)
    """Other [`flockzoo.config.FlockConfig`][flockzoo.config.FlockConfig] fields, e.g.
    `{"reward_beta": 0.2}`."""

    def __post_init__(self) -> None:
        if not isinstance(self.n_agents, int) or self.n_agents < 1:
            raise ValueError(f"n_agents must be an int >= 1, got {self.n_agents!r}")
        if not isinstance(self.max_cycles, int) or self.max_cycles < 1:
            raise ValueError(f"max_cycles must be an int >= 1, got {self.max_cycles!r}")
        if self.state not in STATE_MODES:
            raise ValueError(f"state must be one of {STATE_MODES}, got {self.state!r}")
        if not (math.isfinite(self.reward_scale) and self.reward_scale > 0):
            raise ValueError(f"reward_scale must be a finite number > 0, got {self.reward_scale}")
        if not math.isfinite(self.reward_offset):
            raise ValueError(f"reward_offset must be finite, got {self.reward_offset}")
        if self.arrival not in ARRIVAL_MODES:
            raise ValueError(f"arrival must be one of {ARRIVAL_MODES}, got {self.arrival!r}")
        if not (isinstance(self.gamma, (int, float)) and 0.0 <= self.gamma < 1.0):
            raise ValueError(f"gamma must be a number in [0, 1), got {self.gamma!r}")
        if self.env_options is None:  # an empty "env_options:" line in YAML
            self.env_options = {}
        if not isinstance(self.env_options, Mapping):
            raise TypeError(f"env_options must be a mapping, got {type(self.env_options)}")
        self.env_options = dict(self.env_options)
        if self.arrival == "value" and self.env_options.get("reward_goal", 0.0):
            raise ValueError(
                "env_options['reward_goal'] is the env's raw arrival bonus, which "
                "arrival='value' replaces; set arrival='raw' to learn from it"
            )

    @property
    def goal_value(self) -> float:
        """Learning reward added on the step that reaches the goal (0 with arrival "raw")."""
        config = FlockConfig.from_options(self.env_options)
        if self.arrival == "raw" or config.version == 1:
            return 0.0
        reward_max = config.reward_max
        return arrival_value(self.gamma, reward_max, self.reward_offset, self.reward_scale)

    def flock_options(self) -> dict[str, Any]:
        """FlockConfig options of the env (the raw arrival bonus off with arrival "value")."""
        if self.arrival == "raw":
            return dict(self.env_options)
        return {**self.env_options, "reward_goal": 0.0}

    @classmethod
    def from_dict(cls, config: Mapping[str, Any] | None) -> FlockzooTaskConfig:
        """Defaults updated by `config` (`None` or `{}`: the defaults); unknown keys raise."""
        config = dict(config or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(config) - known)
        if unknown:
            raise TypeError(
                f"unknown flockzoo task option(s) {unknown}; known: {sorted(known)} "
                "(FlockConfig fields go under env_options)"
            )
        return cls(**config)

    @classmethod
    def from_yaml(cls, path: str | os.PathLike[str]) -> FlockzooTaskConfig:
        """Read a YAML mapping of options (an empty file gives the defaults)."""
        with open(path) as stream:
            loaded = yaml.safe_load(stream)
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, Mapping):
            raise ValueError(f"{path}: a task config must be a YAML mapping, got {type(loaded)}")
        loaded = {k: v for k, v in loaded.items() if k != "defaults"}  # hydra's header
        return cls.from_dict(loaded)

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (what BenchMARL stores as `task.config`)."""
        return copy.deepcopy(dataclasses.asdict(self))


class ArrivalValue(Transform):
    """Adds `value` to each robot's learning reward on the step its flock reaches the goal.

    That step terminates the episode, so a TD target has no bootstrap after it; without a
    value there, arriving would forfeit every later (positive) reward and a critic would learn
    that staying out of the goal pays more. `flockzoo train` adds the same value to its
    replay transitions (`Derived.goal_value`); this transform does it inside BenchMARL's env.
    """

    def __init__(self, value: float) -> None:
        super().__init__(in_keys=[(GROUP, "reward")], out_keys=[(GROUP, "reward")])
        self.value = float(value)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get((GROUP, "reward"))
        arrived = next_tensordict.get((GROUP, "terminated")).to(reward.dtype)
        next_tensordict.set((GROUP, "reward"), reward + self.value * arrived)
        return next_tensordict


class FlockzooClass(TaskClass):
    """Builds [`FlockingEnv`][flockzoo.envs.torchrl.FlockingEnv] for BenchMARL and describes its
    specs.

    `config` is completed with
    [`FlockzooTaskConfig`][flockzoo.integrations.benchmarl.FlockzooTaskConfig]'s defaults and
    validated here, so `task.config` is always the full dict (never `None`, whichever way BenchMARL
    builds the task: `get_task()`, `get_task({...})`, `get_from_yaml(path)` or a reload from a
    checkpoint's pickle).
    """

    def __init__(self, name: str, config: Mapping[str, Any] | None) -> None:
        super().__init__(name=name, config=FlockzooTaskConfig.from_dict(config).to_dict())

    @property
    def options(self) -> FlockzooTaskConfig:
        """`self.config` as a validated dataclass (BenchMARL may edit the dict in place)."""
        return FlockzooTaskConfig.from_dict(self.config)

    def get_env_fun(
        self,
        num_envs: int,
        continuous_actions: bool,
        seed: int | None,
        device: Any,
    ) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("flockzoo's actions are continuous; pick a continuous algorithm")
        options = self.options
        # flockzoo's env is natively batched: num_envs worlds in one tensor step, so BenchMARL
        # uses it as is (no SerialEnv/ParallelEnv around it).
        return lambda: FlockingEnv(
            num_envs=num_envs,
            n_agents=options.n_agents,
            scenario=options.scenario,
            max_cycles=options.max_cycles,
            device=device,
            seed=seed,
            scenario_seed=options.scenario_seed,
            **options.flock_options(),
        )

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return self.options.max_cycles

    def has_render(self, env: EnvBase) -> bool:
        # FlockingEnv has no render(); use flockzoo.render or `flockzoo render` for videos.
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"robot_{i}" for i in range(self.options.n_agents)]}

    def get_env_transforms(self, env: EnvBase) -> list[Transform]:
        options = self.options
        transforms: list[Transform] = [
            # (r - offset) * scale, written as torchrl's standard-normal form (r - loc) / scale.
            RewardScaling(
                loc=options.reward_offset,
                scale=1.0 / options.reward_scale,
                standard_normal=True,
                in_keys=[(GROUP, "reward")],
            )
        ]
        if options.goal_value:
            transforms.append(ArrivalValue(options.goal_value))
        if options.state == "flat":
            transforms.append(FlattenObservation(-3, -1, in_keys=["state"]))
        return transforms

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched
        return Composite(
            {
                GROUP: Composite(
                    observation=spec[GROUP, "observation"].clone(), shape=spec[GROUP].shape
                )
            }
        )

    def info_spec(self, env: EnvBase) -> Composite | None:
        # The metrics are per world, at the root ("info", <metric>); BenchMARL's info spec is
        # per group. BenchMARL still logs the root metrics (collection/info/<metric>).
        return None

    def state_spec(self, env: EnvBase) -> Composite | None:
        if self.options.state == "none":
            return None
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "flockzoo"

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """Share of the batch's finished episodes whose flock reached the goal."""
        done = batch.get(("next", "done"))
        if not bool(done.any()):
            return {}
        reached = batch.get(("next", "terminated")) & done
        return {"collection/success_rate": float(reached.sum()) / float(done.sum())}


class FlockzooTask(Task):
    """BenchMARL's enum of flockzoo tasks (one: the scenario is a config option)."""

    FLOCKING = None

    @staticmethod
    def associated_class() -> type[FlockzooClass]:
        return FlockzooClass

    def get_from_yaml(self, path: str | None = None) -> FlockzooClass:
        """The task from a YAML file, or with the defaults when `path` is None.

        BenchMARL's own version reads `benchmarl/conf/task/<env>/<task>.yaml` inside the
        installed BenchMARL package, where flockzoo has no file: the defaults live in
        [`FlockzooTaskConfig`][flockzoo.integrations.benchmarl.FlockzooTaskConfig] instead.
        """
        config = FlockzooTaskConfig() if path is None else FlockzooTaskConfig.from_yaml(path)
        return self.get_task(config=config.to_dict())


# ------------------------------------------------------------------------------------------
# Running experiments and evaluating their policies
# ------------------------------------------------------------------------------------------
def experiment_config(**overrides: Any) -> ExperimentConfig:
    """BenchMARL's default `ExperimentConfig` with `overrides` set (names checked).

    Defaults differ from BenchMARL's in two ways: `loggers=["csv"]` (no wandb account
    needed) and `render=False` (FlockingEnv has no renderer).
    """
    config = ExperimentConfig.get_from_yaml()
    settings: dict[str, Any] = {"loggers": ["csv"], "render": False, **overrides}
    for name, value in settings.items():
        if not hasattr(config, name):
            raise TypeError(f"ExperimentConfig has no field {name!r}")
        setattr(config, name, value)
    return config


def make_experiment(
    algorithm: str,
    task: FlockzooClass,
    seed: int,
    config: ExperimentConfig,
    algorithm_options: Mapping[str, Any] | None = None,
) -> Experiment:
    """A BenchMARL `Experiment` of `algorithm` (a key of
    [`ALGORITHMS`][flockzoo.integrations.benchmarl.ALGORITHMS]) on `task`.

    Actor and critic are BenchMARL's default MLP (`MlpConfig.get_from_yaml()`); algorithm
    settings are BenchMARL's defaults updated by `algorithm_options`.
    """
    try:
        algorithm_class = ALGORITHMS[algorithm.lower()]
    except KeyError:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {sorted(ALGORITHMS)}") from None
    algorithm_config = algorithm_class.get_from_yaml()
    for name, value in (algorithm_options or {}).items():
        if not hasattr(algorithm_config, name):
            raise TypeError(f"{algorithm_class.__name__} has no field {name!r}")
        setattr(algorithm_config, name, value)
    return Experiment(
        task=task,
        algorithm_config=algorithm_config,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
    )


def as_policy(experiment: Experiment) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The experiment's trained policy as a `flockzoo.evaluation.Policy`.

    Deterministic (the mean action of stochastic policies, no exploration noise), so that
    BenchMARL's policies are scored exactly as `flockzoo evaluate` scores flockzoo's DDPG
    actor: `flockzoo.evaluation.evaluate(as_policy(experiment), n_agents=9, ...)`.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    policy = experiment.policy
    device = experiment.config.sampling_device

    def act(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        b, n, _ = obs.shape  # obs (B, n, D) -> action (B, n, 2); the actor is decentralized
        td = TensorDict(
            {GROUP: TensorDict({"observation": obs.to(device)}, batch_size=(b, n))},
            batch_size=(b,),
        )
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return policy(td).get((GROUP, "action")).to(obs.device)

    return act


def csv_scalars(experiment: Experiment, name: str) -> list[tuple[int, float]]:
    """(iteration, value) rows of one scalar of the experiment's CSV log (`loggers=["csv"]`),
    e.g. `"eval/reward/episode_reward_mean"`; empty when it was not logged."""
    # torchrl's CSV logger writes <save_folder>/<name>/<name>/scalars/<key with / as _>.csv
    path = Path(experiment.folder_name) / experiment.name / "scalars"
    path = path / f"{name.replace('/', '_')}.csv"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        step, value = line.split(",")[:2]
        rows.append((int(float(step)), float(value)))
    return rows


__all__ = [
    "ALGORITHMS",
    "INSTALL_HINT",
    "STATE_MODES",
    "FlockzooClass",
    "FlockzooTask",
    "FlockzooTaskConfig",
    "as_policy",
    "csv_scalars",
    "experiment_config",
    "make_experiment",
]
