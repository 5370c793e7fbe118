"""The DDPG training loop: collect -> extend buffer -> update -> log -> checkpoint.

Each epoch starts fresh episodes (``collector.reset()``), runs ``steps_per_epoch`` env steps
in batches of ``update_every`` steps and follows each batch with ``updates_per_step`` gradient
updates per step (default one, the paper's Algorithm 1), then evaluates the actor without
noise on held-out episodes (every ``eval_every`` epochs, :mod:`flockzoo.training.selection`),
writes a checkpoint, the best checkpoint when the evaluation beats every earlier one, a CSV
row and the plots.
Resuming loads the last checkpoint, rebuilds the replay buffer from the per-epoch chunks and
restores every generator, so with one collector worker the resumed run equals the
uninterrupted one; ``train(..., resume=RUN, epochs=N)`` extends a finished run to N epochs.
The run folder is locked while a run writes it (:func:`~flockzoo.training.checkpoint.run_lock`);
Ctrl-C raises :class:`TrainingInterrupted`, which names the run and its last saved epoch.
(With several worker processes the workers' env generators are not saved: a resumed
multi-worker run continues from the checkpoint but is not bit-identical; the same holds for
Ray collectors, :mod:`flockzoo.training.distributed`.)
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModule
    from torchrl.data import ReplayBuffer
    from torchrl.modules import AdditiveGaussianModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.envs.torchrl import GROUP, FlockingEnv
from flockzoo.training import builders
from flockzoo.training.checkpoint import (
    CheckpointError,
    epoch_file,
    latest_epoch,
    load_checkpoint,
    load_chunk,
    load_run_config,
    run_lock,
    save_checkpoint,
    save_chunk,
    write_run_config,
)
from flockzoo.training.config import TrainConfig
from flockzoo.training.logs import QScale, TensorBoardLog, plot_curves, write_rows
from flockzoo.training.selection import (
    EVAL_COLUMNS,
    best_row,
    due,
    evaluate_actor,
    no_evaluation,
    sync_best,
    write_best,
)

if TYPE_CHECKING:  # the progress bar is imported when it is shown
    from tqdm import tqdm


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
    """Training episodes (exploration noise on) that ended at the goal this epoch."""
    episodes: int = 0
    """Training episodes that ended this epoch (goal or time limit)."""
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
            "train_success": self.successes / self.episodes if self.episodes else math.nan,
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
    """What a run keeps per population, a (scenario, size) pair: env, exploration noise,
    collector and replay.

    The actor, critic, loss and optimizers are shared by every population (the shared actor
    and the per-robot and local critics do not depend on n, and no actor or critic depends
    on the map); a run with one size and one scenario has one population.
    """

    agents: int
    scenario: str
    env: FlockingEnv
    noise: AdditiveGaussianModule
    collector: Any
    buffer: ReplayBuffer
    remote: bool
    """Whether collection runs outside this process (then weights are pushed after updates
    and the env generators are not part of the checkpoint)."""
    _batches: Iterator[TensorDictBase] | None = None

    @classmethod
    def build(cls, config: TrainConfig, env: FlockingEnv, actor: TensorDictModule) -> Population:
        """The per-population pieces for ``config`` (a one-population config,
        ``for_population``)."""
        noise = builders.make_exploration(config, env)
        policy = builders.exploration_policy(actor, noise)
        return cls(
            agents=config.agents,
            scenario=config.scenario,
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


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGINT) during :func:`train`: the run folder holds every epoch up to
    ``epoch`` (None: none yet) and continues with ``flockzoo train --resume RUN``."""

    def __init__(self, run: Path, epoch: int | None) -> None:
        self.run, self.epoch = run, epoch
        saved = f"epochs 0-{epoch} are saved" if epoch is not None else "no epoch ended yet"
        super().__init__(f"training interrupted: {saved} in {run}")

    @property
    def resume_command(self) -> str:
        return f"flockzoo train --resume {self.run}"


def _rng_state(populations: list[Population]) -> dict:
    """Every generator's state as tensors and plain Python values (weights-only loadable)."""
    return {
        "torch": torch.get_rng_state(),
        "python": random.getstate(),
        "envs": [p.local_env.core.rng_state() if p.local_env else None for p in populations],
    }


def _set_rng_state(state: dict, populations: list[Population]) -> None:
    torch.set_rng_state(state["torch"])
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    for population, env_state in zip(populations, state["envs"], strict=False):
        if population.local_env is not None and env_state is not None:
            population.local_env.core.set_rng_state(env_state)


def _check_same_shapes(config: TrainConfig, envs: list[FlockingEnv]) -> None:
    """Every population's observations and state grid must fit the one actor and critic: the
    size-free pieces take any n, and no map changes a shape (observations are local, the
    state grid normalises positions by the scenario's bounds); checked, not assumed, for
    scenario files."""
    first = envs[0].core
    for (scenario, n), env in zip(config.populations, envs, strict=True):
        core = env.core
        if core.obs_dim != first.obs_dim or core.state_shape[-1] != first.state_shape[-1]:
            raise ValueError(
                f"TrainConfig.scenario_mix: scenario {scenario!r} (n = {n}) gives observations "
                f"of {core.obs_dim} values and {core.state_shape[-1]} state channels, the "
                f"first population ({config.scenario!r}) {first.obs_dim} and "
                f"{first.state_shape[-1]}: one actor and critic cannot serve both"
            )


def _init_actor_from(actor: TensorDictModule, source: str) -> None:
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


def _prepare_run(
    config: TrainConfig, run: Path, resume: bool, epochs: int | None, progress: bool | None
) -> tuple[TrainConfig, dict | None]:
    """The run's config and (when resuming) its last checkpoint; the caller holds the lock."""
    overrides: dict[str, Any] = {
        k: v for k, v in (("epochs", epochs), ("progress", progress)) if v is not None
    }
    if not resume:
        if latest_epoch(run) is not None:
            raise CheckpointError(
                f"{run} already holds a run; resume it with --resume {run} or choose another --out"
            )
        config = dataclasses.replace(config, **overrides)
        write_run_config(run, config)
        return config, None
    saved = load_run_config(run)
    last = latest_epoch(run)
    if last is None:  # stopped before its first epoch ended: start it again from its config
        return dataclasses.replace(saved, **overrides), None
    payload = load_checkpoint(epoch_file(run / "checkpoints", last), saved)
    if epochs is not None and epochs < last + 1:
        raise ValueError(
            f"epochs={epochs}: {run} has already trained {last + 1} epochs; a run can be "
            "extended, not shortened"
        )
    return dataclasses.replace(saved, **overrides), payload


def train(
    config: TrainConfig,
    resume: str | Path | None = None,
    *,
    epochs: int | None = None,
    progress: bool | None = None,
    on_epoch: Callable[[dict[str, float]], None] | None = None,
) -> RunResult:
    """Train DDPG as configured (or continue the run in ``resume``); returns the run's rows.

    ``epochs`` overrides the epoch budget; with ``resume`` it extends the run (to ``epochs``
    epochs in all; its config.json is updated). ``progress`` overrides the progress bar.
    ``on_epoch(row)`` is called after each epoch's checkpoint (and best checkpoint) is
    written, with the row plus ``best_epoch`` (the run's best evaluated epoch so far, NaN
    before the first evaluation). Another process
    training into the same folder, a broken checkpoint or a config mismatch raise
    :class:`CheckpointError`; Ctrl-C raises :class:`TrainingInterrupted`.
    """
    run = Path(resume if resume is not None else config.out)
    if resume is not None:
        load_run_config(run)  # a clear error, and no folder created, for a wrong path
    run.mkdir(parents=True, exist_ok=True)
    with run_lock(run):
        config, payload = _prepare_run(config, run, resume is not None, epochs, progress)
        if payload is not None and payload["epoch"] + 1 >= config.epochs:
            warnings.warn(
                f"{run} already finished its {config.epochs} epochs: nothing to resume; extend "
                f"it with epochs=N (flockzoo train --resume {run} --epochs N), N > "
                f"{config.epochs}",
                stacklevel=2,
            )
            return RunResult(run, list(payload["state"]["rows"]))
        trainer = _Trainer(config, run, payload, on_epoch)  # checks every file it reads
        if resume is not None:
            saved = load_run_config(run)
            if saved.epochs != config.epochs:  # extended: the run's budget is the new one
                write_run_config(run, dataclasses.replace(saved, epochs=config.epochs))
        return trainer.run()


class _Trainer:
    """One session of a run: the networks, populations and counters, built or restored."""

    def __init__(
        self,
        config: TrainConfig,
        run: Path,
        payload: dict | None,
        on_epoch: Callable[[dict[str, float]], None] | None,
    ) -> None:
        self.config, self.run_dir, self.on_epoch = config, run, on_epoch
        self.derived = config.derived
        torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        random.seed(config.seed)

        pieces = [config.for_population(n, scenario) for scenario, n in config.populations]
        envs = [builders.make_env(piece) for piece in pieces]
        self.env = envs[0]
        _check_same_shapes(config, envs)
        self.actor = builders.make_actor(config, self.env.core.obs_dim)
        if config.init_actor is not None and payload is None:
            _init_actor_from(self.actor, config.init_actor)
        critic = builders.make_critic_module(
            config, self.env.core.state_shape[-1], self.env.core.obs_dim
        )
        # the loss copies the actor into its target network, so any initial weights go in first
        self.loss, self.target_updater = builders.make_loss(config, self.actor, critic)
        self.optim_actor = torch.optim.Adam(
            self.loss.actor_network_params.values(True, True), lr=config.lr_actor
        )
        self.optim_critic = torch.optim.Adam(
            self.loss.value_network_params.values(True, True), lr=config.lr_critic
        )
        self.populations = [
            Population.build(piece, e, self.actor) for piece, e in zip(pieces, envs, strict=True)
        ]
        self.rows: list[dict[str, float]] = []
        self.start_epoch, self.updates, self.total_frames, self.wall_before = 0, 0, 0, 0.0
        if payload is not None:
            self._restore(payload)

    def _restore(self, payload: dict) -> None:
        """Load the checkpoint's state and rebuild the replay buffers from the chunks."""
        path = epoch_file(self.run_dir / "checkpoints", payload["epoch"])
        state = payload["state"]
        try:
            self.loss.load_state_dict(state["loss"])
            self.optim_actor.load_state_dict(state["optim_actor"])
            self.optim_critic.load_state_dict(state["optim_critic"])
            for population, noise_state in zip(self.populations, state["noise"], strict=True):
                population.noise.load_state_dict(noise_state)
            rows = list(state["rows"])  # the checkpoint's, not the CSV's: it may lag by a row
            updates, frames, wall = state["updates"], state["frames"], state["wall_time"]
            rng = state["rng"]
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise CheckpointError(
                f"checkpoint {path} does not hold a usable training state for this run: "
                f"{type(error).__name__}: {error}"
            ) from error
        for epoch in range(payload["epoch"] + 1):
            chunk = load_chunk(epoch_file(self.run_dir / "buffer", epoch), epoch)
            population = self.populations[epoch % len(self.populations)]
            population.buffer.extend(chunk.to(self.config.device))
        for row in rows:  # runs from before evaluation during training have no eval columns
            for key in EVAL_COLUMNS:
                row.setdefault(key, math.nan)
        self.rows = rows
        sync_best(self.run_dir, self.config, rows)  # the best file of the rows resumed from
        self.start_epoch = payload["epoch"] + 1
        self.updates, self.total_frames, self.wall_before = updates, frames, wall
        try:
            _set_rng_state(rng, self.populations)
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise CheckpointError(
                f"checkpoint {path} holds unusable generator states: {error}"
            ) from error
        for population in self.populations:
            if population.remote:
                population.collector.update_policy_weights_()

    def run(self) -> RunResult:
        config = self.config
        tensorboard = TensorBoardLog(self.run_dir / "tensorboard") if config.tensorboard else None
        bar = None
        if config.progress:
            from tqdm import tqdm

            per_epoch = self.derived.batches_per_epoch
            bar = tqdm(
                total=config.epochs * per_epoch,
                initial=self.start_epoch * per_epoch,
                desc="ddpg",
                unit="batch",
            )
        started = time.perf_counter()
        interrupted = False
        try:
            for epoch in range(self.start_epoch, config.epochs):
                population = self.populations[epoch % len(self.populations)]
                stats, chunks = self._collect_and_update(population, bar)
                scores = (
                    evaluate_actor(config, self.actor) if due(config, epoch) else no_evaluation()
                )
                wall = self.wall_before + time.perf_counter() - started
                row = {**stats.row(epoch, self.updates, self.total_frames, wall), **scores}
                self.rows.append(row)
                if bar is not None:
                    bar.set_postfix(reward=f"{row['reward']:.1f}", q=f"{row['q_value']:.2f}",
                                    eval_success=f"{row['eval_success']:.2f}")  # fmt: skip
                self._save(epoch, chunks, wall)
                if tensorboard is not None:
                    tensorboard.log(row)
                if self.on_epoch is not None:
                    best = best_row(self.rows)
                    self.on_epoch({**row, "best_epoch": best["epoch"] if best else math.nan})
        except KeyboardInterrupt:
            interrupted = True
            raise TrainingInterrupted(self.run_dir, latest_epoch(self.run_dir)) from None
        finally:
            if bar is not None:
                bar.close()
            if tensorboard is not None:
                tensorboard.close()
            for population in self.populations:
                try:
                    population.collector.shutdown()
                except Exception:  # a second error would hide the first
                    if not interrupted:
                        raise
        return RunResult(self.run_dir, self.rows)

    def _collect_and_update(
        self, population: Population, bar: tqdm | None
    ) -> tuple[EpochStats, list]:
        """One epoch: fresh episodes, batches of ``update_every`` steps, each followed by its
        gradient updates."""
        config, derived = self.config, self.derived
        buffer = population.buffer
        population.collector.reset()
        stats = EpochStats(agents=population.agents)
        chunks = []
        for _ in range(derived.batches_per_epoch):
            batch = population.next_batch()
            for each in self.populations:  # one noise schedule over the run's frames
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
            self.total_frames += transitions.numel()
            if len(buffer) >= config.warmup_steps * derived.worlds:
                # every size that has collected takes its turn, update by update, so the
                # actor never follows one population for a whole epoch
                ready = [p.buffer for p in self.populations if len(p.buffer) > 0]
                for _ in range(derived.updates_per_batch):
                    self._update(ready[self.updates % len(ready)].sample(), stats)
                for each in self.populations:
                    if each.remote:
                        each.collector.update_policy_weights_()
            if bar is not None:
                bar.update(1)
        return stats, chunks

    def _update(self, sample: TensorDictBase, stats: EpochStats) -> None:
        """One DDPG update: critic always, actor after ``actor_warmup_updates``, targets."""
        out = self.loss(sample)
        train_actor = self.updates >= self.config.actor_warmup_updates
        self.optim_actor.zero_grad()
        self.optim_critic.zero_grad()
        total = out["loss_value"]
        if train_actor:
            total = total + out["loss_actor"]
        total.backward()
        self.optim_critic.step()
        if train_actor:
            self.optim_actor.step()
        self.target_updater.step()
        self.updates += 1
        stats.q_values.append(float(out["pred_value"].detach().mean()))
        stats.critic_losses.append(float(out["loss_value"].detach()))
        stats.actor_losses.append(float(out["loss_actor"].detach()))

    def _save(self, epoch: int, chunks: list, wall: float) -> None:
        """The epoch's replay chunk, then its checkpoint, then the CSV and the plots."""
        # torch.cat hands TensorDicts to TensorDict's own cat (torch's stubs say Tensor)
        chunk = cast(TensorDictBase, torch.cat(chunks)) if len(chunks) > 1 else chunks[0]
        save_chunk(epoch_file(self.run_dir / "buffer", epoch), epoch, chunk)
        state = {
            "actor": self.actor.state_dict(),
            "loss": self.loss.state_dict(),
            "optim_actor": self.optim_actor.state_dict(),
            "optim_critic": self.optim_critic.state_dict(),
            "noise": [p.noise.state_dict() for p in self.populations],
            "updates": self.updates,
            "frames": self.total_frames,
            "wall_time": wall,
            "rng": _rng_state(self.populations),
            "rows": self.rows,
        }
        save_checkpoint(self.run_dir, epoch, self.config, state)
        if best_row(self.rows) is self.rows[-1]:  # this epoch's evaluation beats every earlier
            write_best(self.run_dir, self.config, self.rows[-1], state["actor"])
        write_rows(self.run_dir / "metrics.csv", self.rows)
        config = self.config
        plot_curves(
            self.rows,
            self.run_dir,
            self.env.config.reward_max,
            q_scale=QScale(config.gamma, config.reward_scale, config.reward_offset),
        )
