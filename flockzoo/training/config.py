"""Every setting of a training run (TD3 or DDPG) in one typed dataclass; `flockzoo train
--help` is generated from it (the field docstrings are the help text, so they are plain text).

Defaults are the paper's where it gives a value: Adam with lr 3e-4 for the critic, batch 32,
50 epochs of 1,000 steps, reward beta = 0.1 (a [`FlockConfig`][flockzoo.config.FlockConfig]
field), the paper's 100 robots on the default scenario. Where it gives none, or where its
reading did not learn or did not hold what it learned, the default is flockzoo's and its field
says why (gamma, critic, algorithm, the actor's learning rate).
Values derived from the settings (frames per epoch, updates per batch, buffer size) are
computed in one place, [`Derived`][flockzoo.training.Derived], never stored twice.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from flockzoo.baselines.boids import TUNED_BOIDS, BoidsParams
from flockzoo.config import FlockConfig, did_you_mean
from flockzoo.nets.residual import check_residual_scale
from flockzoo.specs import ActorOptions, EnvOptions

CORE_OPTIONS = ("scenario_seed", "backend", "dtype")
"""env_options keys that go to the simulator core, not to
[`FlockConfig`][flockzoo.config.FlockConfig] (the env takes both kinds)."""

ACTORS = ("shared", "paper", "residual")
"""Actor kinds of [`TrainConfig.actor`][flockzoo.training.TrainConfig.actor]."""

RESIDUAL_OPTIONS: dict[str, Any] = {
    "scale": 0.5,
    "safety_radius": 0.0,
    "crowd_radius": 0.0,
    "mirror": False,
    "lookahead_weight": 0.0,
}
"""The residual actor's options and their defaults
([`TrainConfig.actor_options`][flockzoo.training.TrainConfig.actor_options])."""

ACTOR_OPTIONS: dict[str, dict[str, Any]] = {
    "shared": {},
    "paper": {},
    "residual": RESIDUAL_OPTIONS,
}
"""The options each actor kind reads, with their defaults."""

WORKER_SEED_STRIDE = 1000
"""Collector worker k's env (and, on Ray, noise) seed is `seed + worker_seed_offset(k)`,
`WORKER_SEED_STRIDE * (k + 1)`; the learner's env has offset 0."""


def arrival_value(
    gamma: float, reward_max: float, reward_offset: float, reward_scale: float
) -> float:
    """The learning reward of reaching the goal: gamma / (1 - gamma) x (R_max - reward_offset)
    x reward_scale, the discounted value of staying at the reward cap forever.

    Arriving ends the episode, so its TD target has no bootstrap; paying this value on that
    step makes arriving worth at least as much as any way of staying out of the goal. Used by
    `flockzoo train` (`Derived.goal_value`) and by the BenchMARL task (`arrival: "value"`).
    """
    return gamma / (1.0 - gamma) * (reward_max - reward_offset) * reward_scale


def worker_seed_offset(worker: int) -> int:
    """The seed offset of collector worker (or Ray collector) `worker` (0-based)."""
    return WORKER_SEED_STRIDE * (worker + 1)


@dataclass(frozen=True)
class TrainConfig:
    """A training run (TD3 or DDPG): environment, models, algorithm, budget and outputs."""

    # --- environment ------------------------------------------------------------------------
    agents: int = 100
    """Robots per world (the paper trains 100)."""
    agents_mix: tuple[int, ...] = ()
    """Beyond the paper: more population sizes the same actor and critic train on, one epoch
    each in turn after agents (epoch e uses sizes[e % len(sizes)], sizes = (agents,
    *agents_mix)), each with its own env and replay buffer: a policy that only ever met one
    flock size fails at others (docs/results.md). Needs the size-free pieces: a decentralized
    actor and a per-robot critic."""
    scenario: str = "open"
    """Registered scenario name or GeoJSON file."""
    scenario_mix: tuple[str, ...] = ()
    """Beyond the paper: more scenarios (names or GeoJSON files) the same actor and critic
    train on after scenario, like agents_mix: every (scenario, size) pair is a population
    with its own env and replay buffer, epoch e uses populations[e % len(populations)],
    scenarios varying fastest (so consecutive epochs change map), and every population is
    evaluated. A procedural scenario keeps its env's scenario_seed (env_options, default 0:
    one training map per run); held-out procedural maps are seeds >= 1_000_000
    (flockzoo.scenarios.procedural.EVAL_SEED_START), for flockzoo evaluate. Needs pieces that
    do not depend on the map (every actor and critic: observations and the state grid are
    map-free), and no ray_address."""
    max_cycles: int = 1000
    """Episode length before truncation, in steps."""
    num_envs: int = 1
    """Worlds stepped together by the batched env (per collector worker)."""
    workers: int = 1
    """Collector worker processes (>1 uses torchrl's MultiSyncCollector)."""
    ray_address: str | None = None
    """Ray cluster to collect on: "auto" (the cluster `ray start` runs on this node),
    "HOST:PORT" (the head node), or "local" (a private one-machine instance). Collection then
    runs in ray_collectors remote TorchRL collectors; None (default) never touches Ray.
    Needs the distributed extra (docs/distributed.md)."""
    ray_collectors: int = 1
    """Remote collectors (Ray actors, one CPU each, num_envs worlds each) with
    --ray-address; their batches are stacked, so a batch holds ray_collectors x num_envs
    worlds."""
    env_options: EnvOptions = field(default_factory=dict)
    """Extra FlockConfig fields for the env, e.g. {"reward_beta": 0.2}, and the core's
    scenario_seed (the map of a procedural scenario, default 0), backend and dtype."""

    # --- models -----------------------------------------------------------------------------
    actor: str = "shared"
    """"shared": decentralized MLP, one parameter set for all robots; "paper": the paper's
    centralized CNN over the state grid (needs a square population); "residual": the tuned
    boids plus a learned, bounded correction from each robot's own observation (decentralized,
    shared parameters, any n; it starts as the tuned boids, flockzoo.nets.residual)."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the shared actor (and of the residual actor's MLP)."""
    actor_options: ActorOptions = field(default_factory=dict)
    """Options of the chosen actor (--actor-option KEY=VALUE, repeatable), each checked
    against what that actor reads; a saved config holds every option of its actor. The
    residual actor reads scale (largest correction added to each boids action component, in
    units of v_max, 0 < scale <= 2, default 0.5); safety_radius (m: the correction may not
    point toward LiDAR returns closer than this, surface distance; default 0, off);
    crowd_radius (m: the correction fades out as a robot's nearest LiDAR return comes closer
    than this, so a packed robot acts as the tuned boids; default 0, off, else above the
    LiDAR's range_min); mirror (true: the MLP's output averaged with its mirror image's, so
    the policy cannot learn a turn it would not also make in the mirrored world; default
    false); lookahead_weight (share in [0, 1] of the lookahead direction in the base boids,
    BoidsParams.lookahead_weight, needing env option path_lookahead > 0; default 0, the tuned
    boids as they are). The shared and paper actors read none (flockzoo.nets.residual)."""
    init_actor: str | None = None
    """Run folder, checkpoint or pretrained:NAME (a shipped policy) whose trained actor
    initialises this run's actor (same actor type and widths). The shared actor runs at any
    n, so a policy learned with 9 robots can seed a run with 100 (curriculum over population
    size)."""
    critic: str = "centralized"
    """"centralized" (default): one Q per robot from the whole flock's state grid and joint
    action (a convolutional encoder read at the robot's own cell, plus the grid mean) and the
    robot's own observation and action, learned from each robot's own reward
    (flockzoo.models.CentralizedCritic: MADDPG's per-agent centralized critic, parameters
    shared over robots); "decentralized": Q(own observation, own action) per robot, shared
    parameters (independent DDPG); "grid": one Q per robot from the grid and joint action
    alone, fully convolutional (flockzoo.models.PerRobotCritic); "team": the paper's CNN
    critic, one Q for the flock from the team reward. All but "team" run with
    per_agent_reward=true unless env_options says otherwise (see flock_options). The
    comparison of the four is in docs/results.md."""

    # --- DDPG -------------------------------------------------------------------------------
    algorithm: str = "td3"
    """"td3" (default): DDPG with TD3's three changes (Fujimoto et al. 2018), a second critic
    whose smaller target value is the TD target (clipped double-Q), clipped noise on the target
    action, and the actor and targets updated on every second critic step
    (flockzoo.training.update); or "ddpg", the paper's algorithm. TD3 is the default because it
    is the stable one: on 10 training seeds at the README quickstart's budget the last epoch
    keeps the best epoch's held-out success on all 10 under TD3, on 8 under DDPG
    (docs/training.md). Configs saved before schema 4 read as "ddpg", what they ran."""
    lr_actor: float = 1e-4
    """Adam learning rate of the actor (the paper's 3e-4 until config schema 4). At 3e-4 the
    default recipe's flock drifts away from what it learned in longer runs: at 20 epochs on
    held-out bends the last epoch kept the best epoch's success on 1 of 2 training seeds; at
    1e-4 on every seed measured, with the same success at 4 epochs (docs/training.md)."""
    lr_critic: float = 3e-4
    """Adam learning rate of the critic (paper)."""
    batch_size: int = 32
    """Transitions per gradient update (paper)."""
    gamma: float = 0.999
    """Discount factor (not given by the paper). flock_v1's reward is a per-step cost of at
    least dt, so arriving N steps sooner is worth about dt gamma^T (1 - gamma^N) / (1 - gamma):
    the horizon 1 / (1 - gamma) = 1,000 steps is the episode's max_cycles, and in the reward
    audit (docs/environment.md) the discounted return from the start then orders scripted
    flocks by time to goal (rank correlation >= 0.9 on all 58 maps x sizes, the bootstrap at
    truncation counted) where 0.9 (1 s ahead) and 0.99 do not. flock_v0 runs used 0.9."""
    n_step: int = 1
    """Rewards summed into each stored transition before its TD target bootstraps (n-step
    returns, flockzoo.training.nstep): with flock_v1's horizon a
    one-step critic needs tens of thousands of updates before arriving sooner shows in its
    value at the start; n steps move the value n times as fast (docs/training.md)."""
    tau: float = 0.005
    """Polyak factor of the target networks: target <- (1 - tau) target + tau online."""
    reward_offset: float = 0.0
    """Subtracted from the reward before learning; logs are raw. flock_v1's reward is
    learning-ready as it is (0); flock_v0 runs used its R0, 100."""
    reward_scale: float = 1.0
    """The centred reward is multiplied by this before learning (flock_v1: 1, per-step
    rewards in [-0.78, -0.1]; flock_v0 runs used 1 / (R_max - R0) = 0.01); logged rewards
    are unscaled."""
    noise_sigma: float = 0.2
    """Std of the Gaussian exploration noise added to actions at the start of training."""
    noise_sigma_end: float = 0.05
    """Std the noise anneals to, linearly over the first half of training."""
    warmup_steps: int = 100
    """Env steps collected before the first update."""
    actor_warmup_updates: int = 0
    """Gradient updates that train only the critic before the actor starts learning: with a
    pre-trained actor (--init-actor) a fresh critic's early gradients would unlearn it."""
    update_every: int = 50
    """Env steps per collector batch; updates_per_step gradient updates per step of it
    follow each batch."""
    updates_per_step: float = 1.0
    """Gradient updates per env step (the update-to-data ratio; paper: 1, its Algorithm 1).
    At n = 100 updates, not env steps, take most of a run's time (docs/performance.md)."""
    buffer_size: int | None = None
    """Replay capacity in transitions; None keeps every transition of the run."""

    # --- budget and bookkeeping -------------------------------------------------------------
    epochs: int = 50
    """Training epochs (paper: 50)."""
    steps_per_epoch: int = 1000
    """Env steps per epoch (paper: 1,000)."""
    seed: int = 0
    """Seed of every random generator of the run."""
    device: str = "cpu"
    """Where models and the batched env live: "cpu" or "cuda"."""
    threads: int = 1
    """torch intra-op threads. The networks are small and batches are 32, so more threads buy
    little, and on a loaded machine oversubscribed threads are many times slower."""
    out: str = "runs/ddpg"
    """Run folder: config, metrics.csv, plots, checkpoints."""
    tensorboard: bool = False
    """Also write TensorBoard logs (needs the tensorboard package)."""
    progress: bool = True
    """Show a progress bar."""

    # --- evaluation during training ---------------------------------------------------------
    eval_every: int = 1
    """Epochs between deterministic evaluations of the actor (no exploration noise), after
    every eval_every-th epoch and after the last; 0 disables them (and the best checkpoint).
    Each beats-the-best evaluation writes checkpoints/best.pt, which evaluate, render and
    --init-actor load from a run folder by default (docs/training.md)."""
    eval_episodes: int = 8
    """Episodes per evaluation (parallel worlds, per population size), with the run's scenario,
    max_cycles and env options."""
    eval_seed: int = 1_000_000_000
    """Seed of the held-out evaluation episodes, the same at every evaluation and for every
    training seed (so seeds and epochs are compared on the same episodes). Training worlds are
    seeded with seed, then seed + 1000 (k + 1) for collector worker k (the training_seeds
    property); an eval_seed among those is refused."""

    def flock_options(self) -> dict[str, Any]:
        """The FlockConfig options of every env this run builds (training, evaluation, the
        checkpoint's own evaluate/render): env_options, plus per_agent_reward = (critic !=
        "team") unless env_options sets it, since the per-robot critics learn from each
        robot's own reward and the team critic from the team's."""
        return {"per_agent_reward": self.critic != "team", **self.env_options}

    def flock_config(self) -> FlockConfig:
        """The [`FlockConfig`][flockzoo.config.FlockConfig] of the run's training envs (its
        flock_options without the core's keys): sensor facts, reward weights, limits."""
        fields = {k: v for k, v in self.flock_options().items() if k not in CORE_OPTIONS}
        return FlockConfig.from_options(fields)

    def residual_base(self) -> BoidsParams:
        """The base controller of the residual actor: the tuned boids, steering by the
        lookahead as much as its actor option `lookahead_weight` says."""
        weight = self.actor_options.get("lookahead_weight", RESIDUAL_OPTIONS["lookahead_weight"])
        return dataclasses.replace(TUNED_BOIDS, lookahead_weight=weight)

    def eval_flock_options(self) -> dict[str, Any]:
        """The FlockConfig options of the envs that score this run's actor (the in-training
        evaluation, and flockzoo evaluate / render of its checkpoints): flock_options, except
        that a run training on a fresh map per episode (map_seeds "train") is scored on fresh
        held-out maps (map_seeds "held_out", seeds from EVAL_SEED_START up), never on a
        training map."""
        from flockzoo.scenarios import held_out_map_options

        return held_out_map_options(self.flock_options())

    def __post_init__(self) -> None:
        _check_field_types(self)
        if "version" not in self.env_options:
            # the task version is always written out, so a saved config says which it ran
            object.__setattr__(self, "env_options", {"version": 1, **self.env_options})
        positive = (
            "agents",
            "max_cycles",
            "num_envs",
            "workers",
            "ray_collectors",
            "batch_size",
            "n_step",
            "epochs",
            "steps_per_epoch",
            "update_every",
            "threads",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name} must be an int >= 1, got {value!r}")
        if self.actor not in ACTORS:
            raise ValueError(f"TrainConfig.actor must be one of {ACTORS}, got {self.actor!r}")
        self._check_actor_options()
        if self.critic in _CRITIC_NAMES_BEFORE_SCHEMA_2:
            raise ValueError(
                f"TrainConfig.critic {self.critic!r} is now "
                f"{_CRITIC_NAMES_BEFORE_SCHEMA_2[self.critic]!r} (the critics are named for "
                f"what they are; saved runs migrate by themselves)"
            )
        if self.algorithm not in ALGORITHMS:
            raise ValueError(
                f"TrainConfig.algorithm must be one of {', '.join(map(repr, ALGORITHMS))}, got "
                f"{self.algorithm!r}"
            )
        if self.critic not in CRITICS:
            raise ValueError(
                f"TrainConfig.critic must be one of {', '.join(map(repr, CRITICS))}, got "
                f"{self.critic!r}"
            )
        if not _DEVICE.fullmatch(self.device):
            raise ValueError(
                f"TrainConfig.device must be 'cpu', 'cuda' or 'cuda:N' (N a GPU index), got "
                f"{self.device!r}"
            )
        for name in ("lr_actor", "lr_critic"):
            if not 0.0 < getattr(self, name) < math.inf:
                raise ValueError(
                    f"TrainConfig.{name} must be a finite number > 0, got {getattr(self, name)!r}"
                )
        for name in ("noise_sigma", "noise_sigma_end"):
            if not 0.0 <= getattr(self, name) < math.inf:
                raise ValueError(
                    f"TrainConfig.{name} must be a finite number >= 0, got {getattr(self, name)!r}"
                )
        if self.noise_sigma_end > self.noise_sigma:
            raise ValueError(
                f"TrainConfig.noise_sigma_end ({self.noise_sigma_end}) must not exceed "
                f"noise_sigma ({self.noise_sigma}): the exploration noise anneals down"
            )
        for name in ("reward_offset", "reward_scale"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(
                    f"TrainConfig.{name} must be a finite number, got {getattr(self, name)!r}"
                )
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"TrainConfig.tau must be in (0, 1], got {self.tau}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"TrainConfig.gamma must be in [0, 1), got {self.gamma}")
        if not isinstance(self.actor_warmup_updates, int) or self.actor_warmup_updates < 0:
            raise ValueError(
                f"TrainConfig.actor_warmup_updates must be an int >= 0, got "
                f"{self.actor_warmup_updates!r}"
            )
        per_batch = self.update_every * self.updates_per_step
        if not (self.updates_per_step > 0 and per_batch >= 1 and float(per_batch).is_integer()):
            raise ValueError(
                f"TrainConfig.updates_per_step ({self.updates_per_step}) times update_every "
                f"({self.update_every}) must be a whole number of updates >= 1"
            )
        if self.steps_per_epoch % self.update_every:
            raise ValueError(
                f"TrainConfig.steps_per_epoch ({self.steps_per_epoch}) must be a multiple of "
                f"update_every ({self.update_every})"
            )
        self._check_ray()
        self._check_mix()
        self._check_scenario_mix()
        self._check_eval()
        self._check_map_seeds()
        object.__setattr__(self, "actor_hidden", tuple(int(h) for h in self.actor_hidden))

    def _check_actor_options(self) -> None:
        """Refuse an option the chosen actor does not read (an unknown name with a
        did-you-mean, another actor's option naming that actor) or a bad value (naming the
        option); then hold every option of the actor, its defaults filled in, so a saved
        config says what the actor did."""
        reads = ACTOR_OPTIONS[self.actor]
        options = dict(self.actor_options)
        every = {name for names in ACTOR_OPTIONS.values() for name in names}
        unknown = sorted(set(options) - every)
        if unknown:
            raise ValueError(
                f"unknown actor option(s) {unknown}{did_you_mean(unknown, every)}; the "
                f"{self.actor} actor reads {_listed(reads)}"
            )
        foreign = sorted(set(options) - set(reads))
        if foreign:
            owners = [a for a in ACTORS if set(foreign) <= set(ACTOR_OPTIONS[a])]
            owner = f"the {owners[0]} actor's (--actor {owners[0]})" if owners else "other actors'"
            raise ValueError(
                f"actor option(s) {foreign} are {owner}: the {self.actor} actor does not "
                f"read them (it reads {_listed(reads)})"
            )
        options = {**reads, **{k: _check_actor_option(k, v, reads[k]) for k, v in options.items()}}
        object.__setattr__(self, "actor_options", options)
        if self.actor != "residual":
            return
        for name in ("safety_radius", "crowd_radius"):
            if not 0.0 <= options[name]:
                raise ValueError(f"actor option {name} must be >= 0, got {options[name]!r}")
        check_residual_scale(options["scale"], "actor option scale")
        try:
            self.residual_base()  # BoidsParams holds the rule for lookahead_weight
        except ValueError as error:
            raise ValueError(f"actor option lookahead_weight: {error}") from error
        if options["lookahead_weight"] > 0 and not self.env_options.get("path_lookahead"):
            raise ValueError(
                "actor option lookahead_weight > 0 needs env option path_lookahead > 0 (the "
                "base boids read the lookahead direction from the observation)"
            )

    def _check_mix(self) -> None:
        mix = tuple(self.agents_mix)
        if any(not isinstance(n, int) or n < 1 for n in mix):
            raise ValueError(f"TrainConfig.agents_mix must hold ints >= 1, got {mix!r}")
        object.__setattr__(self, "agents_mix", mix)
        if not mix:
            return
        if self.actor == "paper" or self.critic == "team":
            raise ValueError(
                "TrainConfig.agents_mix needs a decentralized actor ('shared' or 'residual') and "
                "a per-robot critic ('centralized', 'decentralized' or 'grid'; the paper's "
                f"CNN actor and the team critic are sized for one n), got actor={self.actor!r}, "
                f"critic={self.critic!r}"
            )
        if self.ray_address is not None:
            raise ValueError("TrainConfig.agents_mix does not combine with ray_address yet")

    def _check_scenario_mix(self) -> None:
        raw = self.scenario_mix
        if isinstance(raw, str):  # a bare string would be taken as its characters
            raise ValueError(
                f"TrainConfig.scenario_mix must be a tuple of scenario names, got the string "
                f"{raw!r} (write ({raw!r},))"
            )
        mix = tuple(raw)
        if any(not isinstance(s, str) or not s.strip() for s in mix):
            raise ValueError(
                f"TrainConfig.scenario_mix must hold non-empty scenario names, got {mix!r}"
            )
        object.__setattr__(self, "scenario_mix", mix)
        if mix and self.ray_address is not None:
            raise ValueError("TrainConfig.scenario_mix does not combine with ray_address yet")

    def _check_map_seeds(self) -> None:
        mode = self.env_options.get("map_seeds", "fixed")
        if mode == "fixed":
            return
        from flockzoo.scenarios import is_seeded

        if not any(is_seeded(s) for s in self.scenarios):
            raise ValueError(
                f"TrainConfig: env_options map_seeds={mode!r} draws a map per episode of the "
                f"seeded scenarios, but none of {list(self.scenarios)} has seeds (seeded: "
                "obstacles, procedural, procedural_<kind>)"
            )
        if self.num_envs > 1:
            raise ValueError(
                f"TrainConfig: env_options map_seeds={mode!r} needs num_envs = 1 (got "
                f"{self.num_envs}): the worlds of one env share a map, which changes only when "
                "every world resets at once; for more worlds per batch use workers (each "
                "worker env draws its own maps)"
            )

    def _check_eval(self) -> None:
        for name in ("eval_every", "eval_episodes", "eval_seed"):
            value = getattr(self, name)
            low = 1 if name == "eval_episodes" else 0
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"TrainConfig.{name} must be an int >= {low}, got {value!r}")
        if self.eval_every and set(self.eval_seeds) & set(self.training_seeds):
            raise ValueError(
                f"TrainConfig.eval_seed {self.eval_seed} coincides with a training env seed "
                f"{sorted(self.training_seeds)}: evaluation episodes must be held out"
            )

    @property
    def training_seeds(self) -> tuple[int, ...]:
        """Seeds of the training envs' generators: `seed` (the learner's env, one per
        population size), `seed + worker_seed_offset(k)` for collector worker or Ray
        collector k."""
        collectors = self.workers if self.ray_address is None else self.ray_collectors
        workers = collectors if collectors > 1 or self.ray_address is not None else 0
        return (self.seed, *(self.seed + worker_seed_offset(k) for k in range(workers)))

    @property
    def eval_seeds(self) -> tuple[int, ...]:
        """Reset seeds of the evaluation episodes: one round of `eval_episodes` parallel
        worlds, reset with `eval_seed`
        ([`flockzoo.evaluation.evaluate`][flockzoo.evaluation.evaluate])."""
        return (self.eval_seed,)

    @property
    def population_sizes(self) -> tuple[int, ...]:
        """Robots per world of each population the run trains on, in epoch order."""
        return (self.agents, *self.agents_mix)

    @property
    def scenarios(self) -> tuple[str, ...]:
        """Every scenario the run trains on: `(scenario, *scenario_mix)`."""
        return (self.scenario, *self.scenario_mix)

    @property
    def populations(self) -> tuple[tuple[str, int], ...]:
        """(scenario, robots per world) of each population the run trains on, in epoch
        order: every scenario at every size, the scenarios varying fastest. One scenario
        gives [`population_sizes`][flockzoo.training.TrainConfig.population_sizes] in order, so
        agents_mix runs are unchanged."""
        return tuple((s, n) for n in self.population_sizes for s in self.scenarios)

    def for_population(self, agents: int, scenario: str | None = None) -> TrainConfig:
        """This config with one population (size, and scenario when given): what the
        per-population builders read.

        A scenario without seeds loses map_seeds: in a mix such as `corridor` + `procedural`
        with map_seeds "train", the procedural population draws a fresh map per episode and
        the corridor, which has one map, is built as it is (its core would refuse
        map_seeds)."""
        single: dict[str, Any] = {}
        if scenario is not None:
            from flockzoo.scenarios import fixed_map_options

            options = fixed_map_options(scenario, self.env_options)
            single = {"scenario": scenario, "scenario_mix": (), "env_options": options}
        return dataclasses.replace(self, agents=agents, agents_mix=(), **single)

    def _check_ray(self) -> None:
        if self.ray_address is None:
            if self.ray_collectors != 1:
                raise ValueError("TrainConfig.ray_collectors needs ray_address (e.g. 'auto')")
            return
        if not isinstance(self.ray_address, str) or not self.ray_address:
            raise ValueError(
                f"TrainConfig.ray_address must be a non-empty string, got {self.ray_address!r}"
            )
        if self.workers != 1:
            raise ValueError(
                "TrainConfig.workers > 1 and ray_address exclude each other: with Ray, set "
                "ray_collectors instead"
            )
        if self.device != "cpu":
            raise ValueError("Ray collectors run on CPU only: use device='cpu' with ray_address")

    @property
    def derived(self) -> Derived:
        return Derived.of(self)

    def to_json(self) -> str:
        """The config as written into run folders and checkpoints, stamped with
        [`CONFIG_SCHEMA`][flockzoo.training.config.CONFIG_SCHEMA] so a later flockzoo knows
        which defaults it was written under."""
        data = {"schema": CONFIG_SCHEMA, **dataclasses.asdict(self)}
        return json.dumps(data, indent=2, sort_keys=True)

    @staticmethod
    def migrate_file(data: dict[str, Any]) -> dict[str, Any]:
        """`--config FILE`'s mapping (see
        [`migrate_config_file`][flockzoo.training.config.migrate_config_file])."""
        return migrate_config_file(data)

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        """A saved run config, migrated from the schema it was written under (see
        [`migrate_config`][flockzoo.training.config.migrate_config]).

        Raises:
            ValueError: the text is not a JSON object, was written by a newer flockzoo
                (a schema this one does not know) or names unknown fields.
        """
        data = migrate_config(json.loads(text))
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown} in saved config")
        for name in ("actor_hidden", "agents_mix", "scenario_mix"):
            if isinstance(data.get(name), list):
                data[name] = tuple(data[name])
        return cls(**data)

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        return cls.from_json(Path(path).read_text())


CONFIG_SCHEMA = 4
"""Schema of saved run configs (`config.json`, checkpoints, pretrained cards). 0: written
before configs carried a schema; such a config may lack fields whose default has changed since
(see [`migrate_config`][flockzoo.training.config.migrate_config]). 1: every field written, the
task version in `env_options`. 2: the critics named for what they are (schema 1's "local" is
"decentralized", its "robot" is "grid") and "centralized" the default. 3: the residual actor's
five `residual_*` fields are the keys of `actor_options`. 4: "td3" the default algorithm and
1e-4 the actor's learning rate (a config of an older schema that does not name them ran DDPG
at 3e-4)."""

CRITICS = ("centralized", "decentralized", "grid", "team")
"""The critic kinds of [`TrainConfig.critic`][flockzoo.training.TrainConfig.critic]."""
ALGORITHMS = ("td3", "ddpg")
"""The choices of [`TrainConfig.algorithm`][flockzoo.training.TrainConfig.algorithm]."""

_CRITIC_NAMES_BEFORE_SCHEMA_2 = {"local": "decentralized", "robot": "grid"}

_RESIDUAL_FIELDS_BEFORE_SCHEMA_3 = {f"residual_{name}": name for name in RESIDUAL_OPTIONS}
"""The residual actor's fields up to schema 2 and the actor options they are now."""


def migrate_config(data: Any) -> dict[str, Any]:
    """A saved config's fields under today's schema, each older schema migrated explicitly.

    A field a config of schema 0 does not name is read as what that run did, not as today's
    default: no `critic` means the run predates the choice of critic, when the trainer ran the
    paper's centralized team critic; no task `version` in `env_options` means it predates
    flock_v1, so it trained on flock_v0. Every other field added since defaults to the behaviour
    the trainer had before it existed. Schemas 0 and 1 name the critics by their old names
    ("local", "robot"), which read as today's ("decentralized", "grid"). Up to schema 2 the
    residual actor's options were fields of their own (`residual_scale`, ...): a residual run's
    become its `actor_options` (every one the config names; one it does not name is the
    default, what the actor did before the option existed), and another actor's, which it
    never read, are dropped. Up to schema 3 the default algorithm was DDPG: a config that does
    not name one ran DDPG, and one that does not name the actor's learning rate ran 3e-4.

    Raises:
        ValueError: `data` is not an object, or its schema is not a whole number this flockzoo
            knows (a newer flockzoo wrote it: upgrade to read it).
    """
    if not isinstance(data, dict):
        raise ValueError(f"a saved run config is a JSON object, got {type(data).__name__}")
    data = dict(data)
    schema = data.pop("schema", 0)
    if isinstance(schema, bool) or not isinstance(schema, int) or schema < 0:
        raise ValueError(f"saved run config has an invalid schema {schema!r} (a whole number)")
    if schema > CONFIG_SCHEMA:
        raise ValueError(
            f"saved run config has schema {schema}, newer than this flockzoo reads "
            f"(up to {CONFIG_SCHEMA}): upgrade flockzoo to read it"
        )
    if schema == 0:
        data.setdefault("critic", "team")
        if isinstance(data.get("env_options"), dict):
            data["env_options"] = {"version": 0, **data["env_options"]}
    if schema <= 1:
        # schema 1's default was "local": a schema-1 config always names its critic
        critic = data.get("critic")
        if isinstance(critic, str):
            data["critic"] = _CRITIC_NAMES_BEFORE_SCHEMA_2.get(critic, critic)
    if schema <= 2:
        moved = {
            option: data.pop(name)
            for name, option in _RESIDUAL_FIELDS_BEFORE_SCHEMA_3.items()
            if name in data
        }
        if data.get("actor") == "residual" and moved:
            data["actor_options"] = moved
    if schema <= 3:
        data.setdefault("algorithm", "ddpg")
        data.setdefault("lr_actor", 3e-4)
    return data


_WRITTEN_BEFORE_SCHEMA = frozenset({
    "actor", "actor_hidden", "agents", "batch_size", "buffer_size", "device", "env_options",
    "epochs", "gamma", "lr_actor", "lr_critic", "max_cycles", "noise_sigma", "noise_sigma_end",
    "num_envs", "out", "progress", "reward_offset", "reward_scale", "scenario", "seed",
    "steps_per_epoch", "tau", "tensorboard", "threads", "update_every", "warmup_steps", "workers",
})  # fmt: skip
"""The fields every saved run config named before configs carried a schema."""


def migrate_config_file(data: dict[str, Any]) -> dict[str, Any]:
    """`train --config FILE`'s fields. A saved run config (it carries a schema, or names every
    field saved configs always did) migrates like
    [`TrainConfig.from_json`][flockzoo.training.config.TrainConfig.from_json], so an older run's
    config starts the run it was; a hand-written file of a few fields is read as fields over
    today's defaults."""
    if "schema" in data or _WRITTEN_BEFORE_SCHEMA <= data.keys():
        return migrate_config(data)
    return data


_DEVICE = re.compile(r"cpu|cuda(:[0-9]{1,4})?", re.ASCII)
"""TrainConfig.device: cpu, cuda or cuda:N."""


def _listed(names: dict[str, Any]) -> str:
    return ", ".join(names) if names else "none"


def _check_actor_option(name: str, value: Any, default: Any) -> Any:
    """`value` when it has its default's type (an int is a number: JSON writes 1.0 as 1),
    else a `ValueError` naming the option."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"actor option {name} must be true or false, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        raise ValueError(f"actor option {name} must be a number, got {value!r}")
    return value


_PLURALS = {int: "whole numbers", str: "strings"}


@functools.cache
def _field_types() -> dict[str, Any]:
    return typing.get_type_hints(TrainConfig)


def _check_field_types(config: TrainConfig) -> None:
    """Refuse a field whose value is not of its declared type (`ValueError` naming the
    field), before any rule reads it: a damaged config.json (`env_options: []`, `device: 5`)
    then fails in one line saying which field is wrong, not in an attribute error.

    An int is accepted for a float field (JSON writes 1.0 as 1), a list for a tuple field
    (JSON has no tuples); a bool is never a number."""
    for f in fields(config):
        value = getattr(config, f.name)
        hint = _field_types()[f.name]
        if not _is_a(value, hint):
            raise ValueError(
                f"TrainConfig.{f.name} must be {_describe(hint)}, got {value!r} "
                f"({type(value).__name__})"
            )


def _is_a(value: Any, hint: Any) -> bool:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if hint is type(None):
        return value is None
    if origin is tuple:
        return isinstance(value, tuple | list) and all(_is_a(v, args[0]) for v in value)
    if origin is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value)
    if args:  # a union: X | None
        return any(_is_a(value, arg) for arg in args)
    return True


def _describe(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:
        return f"a list of {_PLURALS.get(args[0], str(args[0]))}"
    if origin is dict:
        return "a mapping of names to values"
    if args:
        return " or ".join(_describe(arg) for arg in args)
    names = {bool: "true or false", int: "a whole number", float: "a number", str: "a string"}
    return names.get(hint, "None" if hint is type(None) else str(hint))


@dataclass(frozen=True)
class Derived:
    """Quantities computed from a [`TrainConfig`][flockzoo.training.TrainConfig], in one place."""

    worlds: int
    """Worlds stepped per env step over all workers (local processes or Ray collectors)."""
    frames_per_batch: int
    """Transitions per collector batch (a transition = one world's step)."""
    batches_per_epoch: int
    """Collector batches per epoch."""
    updates_per_batch: int
    """Gradient updates after each batch (`updates_per_step` per env step; the paper's
    Algorithm 1 does one)."""
    buffer_size: int
    """Replay capacity in transitions."""
    total_steps: int
    """Env steps of the whole run."""
    noise_anneal_frames: int
    """Frames over which the exploration noise anneals."""
    goal_value: float
    """Learning reward added to a transition that reaches the goal (it terminates, so its TD
    target has no bootstrap): gamma / (1 - gamma) x (R_max - reward_offset) x reward_scale, the
    discounted value of staying at the reward cap forever. It replaces the env's arrival bonus,
    which the trainer's env turns off: reaching the goal is then worth at least as much as
    any way of staying out of it, instead of forfeiting every later (positive) reward."""

    @classmethod
    def of(cls, config: TrainConfig) -> Derived:
        collectors = config.workers if config.ray_address is None else config.ray_collectors
        reward_max = config.flock_config().reward_max
        worlds = config.num_envs * collectors
        total_steps = config.epochs * config.steps_per_epoch
        return cls(
            worlds=worlds,
            frames_per_batch=config.update_every * worlds,
            batches_per_epoch=config.steps_per_epoch // config.update_every,
            updates_per_batch=round(config.update_every * config.updates_per_step),
            buffer_size=config.buffer_size or total_steps * worlds,
            total_steps=total_steps,
            noise_anneal_frames=max(1, total_steps * worlds // 2),
            goal_value=arrival_value(
                config.gamma, reward_max, config.reward_offset, config.reward_scale
            )
            if config.flock_config().version == 0
            else 0.0,
        )
