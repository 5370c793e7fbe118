"""The DDPG training loop: collect -> extend buffer -> update -> log -> checkpoint.

Each epoch starts fresh episodes (``collector.reset()``), runs ``steps_per_epoch`` env steps
in batches of ``update_every`` steps and follows each batch with ``updates_per_step`` gradient
updates per step (default one, the paper's Algorithm 1), then writes a CSV row, the two plots
and a checkpoint.
Resuming loads the last checkpoint, rebuilds the replay buffer from the per-epoch chunks and
restores every generator, so with one collector worker the resumed run equals the
uninterrupted one. (With several worker processes the workers' env generators are not saved:
a resumed multi-worker run continues from the checkpoint but is not bit-identical; the same
holds for Ray collectors, :mod:`flockzoo.training.distributed`.)
"""

from __future__ import annotations

import math
import random
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.modules import AdditiveGaussianModule

from flockzoo.envs.torchrl import GROUP, FlockingEnv
from flockzoo.training import builders
from flockzoo.training.checkpoint import (
    CheckpointError,
    atomic_save,
    epoch_file,
    latest_epoch,
    load_checkpoint,
    load_run_config,
    save_checkpoint,
)
from flockzoo.training.config import TrainConfig
from flockzoo.training.logs import TensorBoardLog, plot_curves, write_rows


@dataclass
class EpochStats:
    """Running sums over one epoch's batches and updates."""

    agents: int
    """Robots per world of the population this epoch collected with."""
    reward_sum: float = 0.0
    steps: int = 0
    alignment_sum: float = 0.0
    polarization_sum: float = 0.0
    contacts: float = 0.0
    successes: int = 0
    episodes: int = 0
    q_values: list[float] = field(default_factory=list)
    critic_losses: list[float] = field(default_factory=list)
    actor_losses: list[float] = field(default_factory=list)
    frames: int = 0

    def add_batch(self, batch: TensorDictBase) -> None:
        nxt = batch.get("next")
        worlds_steps = nxt.get("done").numel()
        self.reward_sum += float(nxt.get((GROUP, "reward")).mean(-2).sum())
        self.steps += worlds_steps
        info = nxt.get("info")
        self.alignment_sum += float(info.get("alignment").sum())
        self.polarization_sum += float(info.get("polarization").sum())
        contacts = info.get("robot_collisions") + info.get("wall_collisions")
        self.contacts += float(contacts.sum()) / self.agents
        terminated = nxt.get("terminated")
        self.successes += int(terminated.sum())
        self.episodes += int(nxt.get("done").sum())
        self.frames += worlds_steps

    def row(self, epoch: int, updates: int, total_frames: int, wall: float) -> dict[str, float]:
        def mean(values: list[float]) -> float:
            return float(np.mean(values)) if values else math.nan

        steps = max(self.steps, 1)
        return {
            "epoch": epoch,
            "agents": self.agents,
            "reward": self.reward_sum / steps,
            "q_value": mean(self.q_values),
            "critic_loss": mean(self.critic_losses),
            "actor_loss": mean(self.actor_losses),
            "alignment": self.alignment_sum / steps,
            "polarization": self.polarization_sum / steps,
            "collisions": self.contacts / steps,
            "success_rate": self.successes / self.episodes if self.episodes else math.nan,
            "episodes": self.episodes,
            "updates": updates,
            "frames": total_frames,
            "wall_time": wall,
        }


@dataclass
class RunResult:
    """What :func:`train` returns: the run folder and its per-epoch rows."""

    run: Path
    rows: list[dict[str, float]]


@dataclass
class Population:
    """What a run keeps per population size: env, exploration noise, collector and replay.

    The actor, critic, loss and optimizers are shared by every population (the shared actor
    and the per-robot and local critics do not depend on n); a run with one size has one
    population.
    """

    agents: int
    env: FlockingEnv
    noise: AdditiveGaussianModule
    collector: Any
    buffer: ReplayBuffer
    remote: bool
    """Whether collection runs outside this process (then weights are pushed after updates
    and the env generators are not part of the checkpoint)."""
    _batches: Iterator[TensorDictBase] | None = None

    @classmethod
    def build(cls, config: TrainConfig, env: FlockingEnv, actor) -> Population:
        """The per-size pieces for ``config`` (a single-size config, ``for_population``)."""
        noise = builders.make_exploration(config, env)
        policy = builders.exploration_policy(actor, noise)
        return cls(
            agents=config.agents,
            env=env,
            noise=noise,
            collector=builders.make_collector(config, env, policy),
            buffer=builders.make_buffer(config),
            remote=builders.uses_remote_collectors(config),
        )

    def next_batch(self) -> TensorDictBase:
        if self._batches is None:
            self._batches = iter(self.collector)
        return next(self._batches)

    @property
    def local_env(self) -> FlockingEnv | None:
        return None if self.remote else self.env


def _rng_state(populations: list[Population]) -> dict:
    return {
        "torch": torch.get_rng_state(),
        "python": random.getstate(),
        "envs": [p.local_env.core.rng_state() if p.local_env else None for p in populations],
    }


def _set_rng_state(state: dict, populations: list[Population]) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    envs = state.get("envs", [state.get("env")])  # "env": checkpoints of one-size runs
    for population, env_state in zip(populations, envs, strict=False):
        if population.local_env is not None and env_state is not None:
            population.local_env.core.set_rng_state(env_state)


def _init_actor_from(actor, source: str) -> None:
    """Load the trained actor of ``source`` (run folder or checkpoint) into ``actor``."""
    from flockzoo.training.policy import load_actor

    _, trained = load_actor(source)
    try:
        actor.load_state_dict(trained.state_dict())
    except RuntimeError as error:
        raise CheckpointError(
            f"the actor in {source} does not fit this run's actor (actor type and "
            f"--actor-hidden must match): {error}"
        ) from error


def _prepare_run(config: TrainConfig, resume: Path | None) -> tuple[TrainConfig, Path, dict | None]:
    if resume is not None:
        run = Path(resume)
        saved = load_run_config(run)
        last = latest_epoch(run)
        if last is None:
            raise CheckpointError(f"{run} has no checkpoint to resume from")
        payload = load_checkpoint(epoch_file(run / "checkpoints", last), saved)
        return saved, run, payload
    run = Path(config.out)
    if latest_epoch(run) is not None:
        raise CheckpointError(
            f"{run} already holds a run; resume it with --resume {run} or choose another --out"
        )
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(config.to_json())
    return config, run, None


def train(config: TrainConfig, resume: str | Path | None = None) -> RunResult:
    """Train DDPG as configured (or continue the run in ``resume``); returns the run's rows."""
    config, run, payload = _prepare_run(config, Path(resume) if resume is not None else None)
    derived = config.derived
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    random.seed(config.seed)

    sizes = config.population_sizes
    envs = [builders.make_env(config.for_population(n)) for n in sizes]
    env = envs[0]
    actor = builders.make_actor(config, env.core.obs_dim)
    if config.init_actor is not None and payload is None:
        _init_actor_from(actor, config.init_actor)
    critic = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    # the loss copies the actor into its target network, so any initial weights go in first
    loss, target_updater = builders.make_loss(config, actor, critic)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=config.lr_actor)
    optim_critic = torch.optim.Adam(
        loss.value_network_params.values(True, True), lr=config.lr_critic
    )
    populations = [
        Population.build(config.for_population(n), e, actor)
        for n, e in zip(sizes, envs, strict=True)
    ]

    rows: list[dict[str, float]] = []
    start_epoch, updates, total_frames, wall_before = 0, 0, 0, 0.0
    if payload is not None:
        state = payload["state"]
        loss.load_state_dict(state["loss"])
        optim_actor.load_state_dict(state["optim_actor"])
        optim_critic.load_state_dict(state["optim_critic"])
        noises = state["noise"] if isinstance(state["noise"], list) else [state["noise"]]
        for population, noise_state in zip(populations, noises, strict=True):
            population.noise.load_state_dict(noise_state)
        for epoch in range(payload["epoch"] + 1):
            chunk_path = epoch_file(run / "buffer", epoch)
            try:
                chunk = torch.load(chunk_path, weights_only=False)
            except (OSError, RuntimeError, EOFError) as error:
                raise CheckpointError(
                    f"replay chunk {chunk_path} is unreadable: {error}"
                ) from error
            populations[epoch % len(populations)].buffer.extend(chunk.to(config.device))
        rows = list(state["rows"])  # the checkpoint's, not the CSV's: it may lag by a row
        start_epoch = payload["epoch"] + 1
        if start_epoch >= config.epochs:
            warnings.warn(
                f"{run} already finished its {config.epochs} epochs: nothing to resume (a run "
                "continues with its own saved config; start a new run to train longer)",
                stacklevel=2,
            )
        updates, total_frames = state["updates"], state["frames"]
        wall_before = state["wall_time"]
        _set_rng_state(state["rng"], populations)
        for population in populations:
            if population.remote:
                population.collector.update_policy_weights_()

    tensorboard = TensorBoardLog(run / "tensorboard") if config.tensorboard else None
    progress = None
    if config.progress:
        from tqdm import tqdm

        progress = tqdm(
            total=config.epochs * derived.batches_per_epoch,
            initial=start_epoch * derived.batches_per_epoch,
            desc="ddpg",
            unit="batch",
        )
    started = time.perf_counter()
    try:
        for epoch in range(start_epoch, config.epochs):
            population = populations[epoch % len(populations)]
            buffer = population.buffer
            population.collector.reset()
            stats = EpochStats(agents=population.agents)
            chunks = []
            for _ in range(derived.batches_per_epoch):
                batch = population.next_batch()
                for each in populations:  # one noise schedule over the run's frames
                    each.noise.step(batch.numel())
                stats.add_batch(batch)
                transitions = builders.team_transitions(
                    batch,
                    config.reward_scale,
                    config.reward_offset,
                    config.critic,
                    goal_value=derived.goal_value,
                )
                buffer.extend(transitions)
                chunks.append(transitions.cpu())
                total_frames += transitions.numel()
                if len(buffer) >= config.warmup_steps * derived.worlds:
                    # every size that has collected takes its turn, update by update, so the
                    # actor never follows one population for a whole epoch
                    ready = [p.buffer for p in populations if len(p.buffer) > 0]
                    for _ in range(derived.updates_per_batch):
                        sample = ready[updates % len(ready)].sample()
                        out = loss(sample)
                        train_actor = updates >= config.actor_warmup_updates
                        optim_actor.zero_grad()
                        optim_critic.zero_grad()
                        total = out["loss_value"]
                        if train_actor:
                            total = total + out["loss_actor"]
                        total.backward()
                        optim_critic.step()
                        if train_actor:
                            optim_actor.step()
                        target_updater.step()
                        updates += 1
                        stats.q_values.append(float(out["pred_value"].detach().mean()))
                        stats.critic_losses.append(float(out["loss_value"].detach()))
                        stats.actor_losses.append(float(out["loss_actor"].detach()))
                    for each in populations:
                        if each.remote:
                            each.collector.update_policy_weights_()
                if progress is not None:
                    progress.update(1)
            wall = wall_before + time.perf_counter() - started
            row = stats.row(epoch, updates, total_frames, wall)
            rows.append(row)
            if progress is not None:
                progress.set_postfix(reward=f"{row['reward']:.1f}", q=f"{row['q_value']:.2f}")
            atomic_save(
                torch.cat(chunks) if len(chunks) > 1 else chunks[0],
                epoch_file(run / "buffer", epoch),
            )
            state = {
                "actor": actor.state_dict(),
                "loss": loss.state_dict(),
                "optim_actor": optim_actor.state_dict(),
                "optim_critic": optim_critic.state_dict(),
                "noise": [p.noise.state_dict() for p in populations],
                "updates": updates,
                "frames": total_frames,
                "wall_time": wall,
                "rng": _rng_state(populations),
                "rows": rows,
            }
            save_checkpoint(run, epoch, config, state)
            write_rows(run / "metrics.csv", rows)
            plot_curves(rows, run, env.config.reward_max)
            if tensorboard is not None:
                tensorboard.log(row)
    finally:
        if progress is not None:
            progress.close()
        if tensorboard is not None:
            tensorboard.close()
        for population in populations:
            population.collector.shutdown()
    return RunResult(run, rows)
