"""The DDPG training loop, in the shape of TorchRL's `sota-implementations/ddpg/ddpg.py`.

[`train`][flockzoo.training.loop.train] prepares the run folder, builds the session (or
restores it from the last checkpoint) and runs its epochs. Each epoch is a sequence of named
steps, each a short method of the session (`_Trainer`):

```
for epoch:                                  # _Trainer.run_epoch
    collector.reset()                       # fresh episodes
    for batch of update_every env steps:
        collect -> store -> update          # _Trainer.collect / store / update
    evaluate                                # noise-free, held-out episodes, every eval_every
    checkpoint                              # replay chunk, checkpoint, best.pt when best
    log                                     # metrics.csv, plots, TensorBoard, bar, on_epoch
```

The update itself (critic, actor, target networks) is one function,
[`Learner.update`][flockzoo.training.update.Learner.update]; the builders are in
`flockzoo.training.builders`, the per-population pieces in
[`flockzoo.training.populations`][flockzoo.training.populations], the log step in
[`RunLog`][flockzoo.training.logs.RunLog]. Each batch is followed by `updates_per_step`
gradient updates per env step (default one, the paper's Algorithm 1); a run over several
populations (`agents_mix`, `scenario_mix`) collects from one population per epoch, in turn,
while the updates take their samples from every population that has collected, in turn.

Resuming loads the last checkpoint, rebuilds the replay buffers from the per-epoch chunks and
restores every generator, so with one collector worker the resumed run equals the
uninterrupted one; `train(..., resume=RUN, epochs=N)` extends a finished run to N epochs.
The run folder is locked while a run writes it
([`run_lock`][flockzoo.training.checkpoint.run_lock]); Ctrl-C raises
[`TrainingInterrupted`][flockzoo.training.loop.TrainingInterrupted], which names the run and
its last saved epoch. (With several worker processes the workers' env generators are not
saved: a resumed multi-worker run continues from the checkpoint but is not bit-identical; the
same holds for Ray collectors, [`flockzoo.training.distributed`][flockzoo.training.distributed].)
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import random
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flockzoo._extras import missing_train_extra

try:
    import tensordict
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.envs.torchrl import GROUP, FlockingEnv
from flockzoo.training import builders
from flockzoo.training.checkpoint import (
    CheckpointError,
    check_new_run_folder,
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
from flockzoo.training.logs import RunLog
from flockzoo.training.populations import Population, check_same_shapes, rng_state, set_rng_state
from flockzoo.training.selection import (
    EVAL_COLUMNS,
    best_row,
    due,
    evaluate_actor,
    no_evaluation,
    sync_best,
    write_best,
)
from flockzoo.training.update import Learner, UpdateStats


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
        """Add a collected batch's rewards, flocking metrics, contacts and episode ends."""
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

    def add_update(self, update: UpdateStats) -> None:
        """Add one update's Q estimate and losses (the actor's where it was computed: not on
        TD3's delayed updates)."""
        self.q_values.append(update.q_value)
        self.critic_losses.append(update.critic_loss)
        if not math.isnan(update.actor_loss):
            self.actor_losses.append(update.actor_loss)

    def row(self, epoch: int, updates: int, total_frames: int, wall: float) -> dict[str, float]:
        """The epoch's training columns of `metrics.csv` (means over its steps and updates;
        NaN where it made no update or ended no episode)."""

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
    """What [`train`][flockzoo.training.loop.train] returns: the run folder and its
    per-epoch rows."""

    run: Path
    rows: list[dict[str, float]]


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGINT) during [`train`][flockzoo.training.loop.train]: the run folder holds
    every epoch up to `epoch` (None: none yet) and continues with `flockzoo train --resume RUN`."""

    def __init__(self, run: Path, epoch: int | None) -> None:
        self.run, self.epoch = run, epoch
        saved = f"epochs 0-{epoch} are saved" if epoch is not None else "no epoch ended yet"
        super().__init__(f"training interrupted: {saved} in {run}")

    @property
    def resume_command(self) -> str:
        return f"flockzoo train --resume {self.run}"


def train(
    config: TrainConfig,
    resume: str | Path | None = None,
    *,
    epochs: int | None = None,
    progress: bool | None = None,
    on_epoch: Callable[[dict[str, float]], None] | None = None,
) -> RunResult:
    """Train DDPG as configured (or continue the run in `resume`); returns the run's rows.

    Args:
        config: the run's config (ignored with `resume`: the run's own config.json is used).
        resume: a run folder to continue from its last checkpoint.
        epochs: overrides the epoch budget; with `resume` it extends the run (to `epochs`
            epochs in all; its config.json is updated).
        progress: overrides the progress bar.
        on_epoch: called after each epoch's checkpoint (and best checkpoint) is written, with
            the row plus `best_epoch` (the run's best evaluated epoch so far, NaN before the
            first evaluation).

    Raises:
        CheckpointError: another process trains into the same folder, a checkpoint is broken,
            or the config does not match the run.
        TrainingInterrupted: Ctrl-C.
    """
    run = Path(resume if resume is not None else config.out)
    if resume is not None:
        check_device(load_run_config(run).device)  # a clear error, and no folder created
    else:
        check_device(config.device)
        check_new_run_folder(run)  # nothing of a user's folder is overwritten
    run.mkdir(parents=True, exist_ok=True)
    with run_lock(run), _long_lived_objects_frozen():
        config, payload = _prepare_run(config, run, resume is not None, epochs, progress)
        if payload is not None and _finished(run, config, payload):
            return RunResult(run, finish_bookkeeping(run, config, payload))
        trainer = _Trainer(config, run, fresh=payload is None)
        if payload is not None:
            trainer.restore(payload)  # checks every file it reads
        if resume is not None:
            _extend_budget(run, config)
        return trainer.run(on_epoch)


def _check_chunk(path: Path, chunk: TensorDictBase, env: FlockingEnv) -> None:
    """Refuse (`CheckpointError` naming `path`) a replay chunk whose transitions are not of the
    dtype and shape the run's env produces (`env.fake_tensordict()`), e.g. float64
    observations in a float32 run, before it enters the buffer (where it would fail a later
    write or update far from the file)."""
    expected = env.fake_tensordict()
    batch = len(env.batch_size)
    for key, value in chunk.items(True, True):
        model = expected.get(key, None)
        if not isinstance(model, torch.Tensor):
            continue  # keys the env does not make (none today) are the buffer's to check
        if value.dtype != model.dtype or value.shape[1:] != model.shape[batch:]:
            name = "/".join(key) if isinstance(key, tuple) else key
            raise CheckpointError(
                f"replay chunk {path} is malformed: {name} is {value.dtype} of rows "
                f"{tuple(value.shape[1:])}, this run's env makes {model.dtype} of rows "
                f"{tuple(model.shape[batch:])}"
            )


def check_device(device: str) -> None:
    """Refuse (`ValueError` naming TrainConfig.device) a device this torch cannot use here, before
    anything is built or written: `cuda` on a CPU-only torch or a machine without a GPU, `cuda:N`
    past the last GPU."""
    if device == "cpu":
        return
    if not torch.cuda.is_available():
        why = "was built without CUDA" if torch.version.cuda is None else "finds no CUDA GPU"
        raise ValueError(
            f"TrainConfig.device {device!r}: this torch ({torch.__version__}) {why}; train with "
            "--device cpu, or install a CUDA build of torch on a machine with a GPU"
        )
    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        raise ValueError(
            f"TrainConfig.device {device!r}: this machine has {torch.cuda.device_count()} CUDA "
            f"GPU(s), cuda:0 to cuda:{torch.cuda.device_count() - 1}"
        )


def _prepare_run(
    config: TrainConfig, run: Path, resume: bool, epochs: int | None, progress: bool | None
) -> tuple[TrainConfig, dict | None]:
    """The run's config and (when resuming) its last checkpoint; the caller holds the lock.

    A new run writes its config.json here, so that a run stopped before its first epoch
    ended can be resumed from it.
    """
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


def _finished(run: Path, config: TrainConfig, payload: dict) -> bool:
    """Whether the resumed run has no epoch left (it warns, naming how to extend it)."""
    if payload["epoch"] + 1 < config.epochs:
        return False
    warnings.warn(
        f"{run} already finished its {config.epochs} epochs: nothing to resume; extend "
        f"it with epochs=N (flockzoo train --resume {run} --epochs N), N > "
        f"{config.epochs}",
        stacklevel=3,  # train's caller
    )
    return True


def finish_bookkeeping(run: Path, config: TrainConfig, payload: dict) -> list[dict[str, float]]:
    """Write what a session stopped after its last epoch's checkpoint may have left undone
    (`best.pt` / `best.json`, `metrics.csv`, the plots), from the checkpoint `payload`; files
    that are already up to date are left untouched. Returns the run's rows.

    A kill (or Ctrl-C) between the final checkpoint's rename and the log step would otherwise
    leave a "complete" run whose `best.pt` is an older epoch and whose CSV lacks a row.
    """
    from flockzoo.training.logs import QScale, plot_curves, plot_names, rows_csv, write_rows

    rows = [dict(row) for row in payload["state"]["rows"]]
    for row in rows:  # runs from before evaluation during training have no eval columns
        for key in EVAL_COLUMNS:
            row.setdefault(key, math.nan)
    sync_best(run, config, rows)
    csv_file = run / "metrics.csv"
    if not csv_file.is_file() or csv_file.read_bytes() != rows_csv(rows):
        write_rows(csv_file, rows)
    drawn_after = epoch_file(run / "checkpoints", payload["epoch"]).stat().st_mtime
    plots = [run / name for name in plot_names(rows)]
    if any(not p.is_file() or p.stat().st_mtime < drawn_after for p in plots):
        q_scale = QScale(config.gamma, config.reward_scale, config.reward_offset)
        plot_curves(rows, run, config.flock_config().reward_max, q_scale=q_scale)
    return rows


def _extend_budget(run: Path, config: TrainConfig) -> None:
    """Record a resumed run's new epoch budget in its config.json (after the checkpoint it
    resumes from was read and found usable)."""
    saved = load_run_config(run)
    if saved.epochs != config.epochs:
        write_run_config(run, dataclasses.replace(saved, epochs=config.epochs))


def _init_actor_from(actor: TensorDictModule, source: str) -> None:
    """Load the trained actor of `source` (run folder or checkpoint) into `actor`."""
    from flockzoo.training.policy import load_actor

    _, trained = load_actor(source)
    try:
        actor.load_state_dict(trained.state_dict())
    except RuntimeError as error:
        raise CheckpointError(
            f"the actor in {source} does not fit this run's actor (actor type and "
            f"--actor-hidden must match): {error}"
        ) from error


@contextlib.contextmanager
def _long_lived_objects_frozen() -> Iterator[None]:
    """Keep the objects that exist now (the imported libraries': hundreds of thousands
    after importing torch, TensorDict and TorchRL) out of the garbage collector's full passes
    while a run trains (`gc.freeze`), and hand them back after.

    A full pass walks every tracked object, so with those imports loaded one costs as much
    as many updates (`gc.callbacks`, docs/performance.md), and building a run's session set
    one off. Nothing
    is leaked: `gc.unfreeze` returns the objects to the oldest generation. A caller that
    froze objects itself (`gc.get_freeze_count() > 0`, e.g. a pre-fork server) is left as it
    is.
    """
    if gc.get_freeze_count() > 0:
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


class _Trainer:
    """One session of a run: the networks, populations and counters, and the loop's steps.

    Built fresh by `__init__` (seeding every generator from `config.seed`), then either run
    as it is or first brought to the last checkpoint's state by `restore`.
    """

    def __init__(self, config: TrainConfig, run: Path, *, fresh: bool = True) -> None:
        """Seed, then build envs, actor, critic, learner and populations, in this order
        (each may draw from the global generator, so the order is part of the run's
        numbers). `fresh`: a new run, which takes `config.init_actor`'s weights."""
        self.config, self.run_dir = config, run
        self.derived = config.derived
        torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        random.seed(config.seed)

        pieces = [config.for_population(n, scenario) for scenario, n in config.populations]
        envs = [builders.make_env(piece) for piece in pieces]
        self.env = envs[0]
        check_same_shapes(config, envs)
        self.actor = builders.make_actor(config, self.env.core.obs_dim)
        if config.init_actor is not None and fresh:
            _init_actor_from(self.actor, config.init_actor)
        critics = [
            builders.make_critic_module(
                config, self.env.core.state_shape[-1], self.env.core.obs_dim
            )
            for _ in range(2 if config.algorithm == "td3" else 1)
        ]
        self.learner = Learner.build(config, self.actor, *critics)
        self.populations = [
            Population.build(piece, e, self.actor) for piece, e in zip(pieces, envs, strict=True)
        ]
        self.rows: list[dict[str, float]] = []
        self.start_epoch, self.total_frames, self.wall_before = 0, 0, 0.0
        self.started = time.perf_counter()

    # -- restore ------------------------------------------------------------------------------

    def restore(self, payload: dict) -> None:
        """Bring the session to the checkpoint `payload`'s state: networks, optimizers, noise,
        counters and rows, the replay buffers (rebuilt from the per-epoch chunks) and every
        generator; remote collectors get the restored weights.

        Raises:
            CheckpointError: the checkpoint or a chunk does not fit this run.
        """
        path = epoch_file(self.run_dir / "checkpoints", payload["epoch"])
        state = payload["state"]
        try:
            self.learner.load_state_dict(state)
            for population, noise_state in zip(self.populations, state["noise"], strict=True):
                population.noise.load_state_dict(noise_state)
            rows = list(state["rows"])  # the checkpoint's, not the CSV's: it may lag by a row
            frames, wall, rng = state["frames"], state["wall_time"], state["rng"]
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise CheckpointError(
                f"checkpoint {path} does not hold a usable training state for this run: "
                f"{type(error).__name__}: {error}"
            ) from error
        for epoch in range(payload["epoch"] + 1):
            chunk_file = epoch_file(self.run_dir / "buffer", epoch)
            chunk = load_chunk(chunk_file, epoch)
            population = self.populations[epoch % len(self.populations)]
            _check_chunk(chunk_file, chunk, population.env)
            try:
                population.buffer.extend(chunk.to(self.config.device))
            except ValueError as error:  # keys or shapes other than the earlier chunks'
                raise CheckpointError(f"replay chunk {chunk_file} does not fit: {error}") from None
        for row in rows:  # runs from before evaluation during training have no eval columns
            for key in EVAL_COLUMNS:
                row.setdefault(key, math.nan)
        self.rows = rows
        sync_best(self.run_dir, self.config, rows)  # the best file of the rows resumed from
        self.start_epoch = payload["epoch"] + 1
        self.total_frames, self.wall_before = frames, wall
        try:
            set_rng_state(rng, self.populations)
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise CheckpointError(
                f"checkpoint {path} holds unusable generator states: {error}"
            ) from error
        self.sync_weights()

    # -- the epochs ---------------------------------------------------------------------------

    def run(self, on_epoch: Callable[[dict[str, float]], None] | None = None) -> RunResult:
        """The remaining epochs, then the collectors shut down (also on an error or Ctrl-C).

        Raises:
            TrainingInterrupted: Ctrl-C; every finished epoch is saved.
        """
        log = RunLog(
            self.run_dir,
            self.config,
            self.env.config.reward_max,
            start_epoch=self.start_epoch,
            batches_per_epoch=self.derived.batches_per_epoch,
            on_epoch=on_epoch,
        )
        self.started = time.perf_counter()
        interrupted = False
        try:
            for epoch in range(self.start_epoch, self.config.epochs):
                self.run_epoch(epoch, log)
        except KeyboardInterrupt:
            interrupted = True
            raise TrainingInterrupted(self.run_dir, latest_epoch(self.run_dir)) from None
        finally:
            log.close()
            self.shutdown(quiet=interrupted)
        return RunResult(self.run_dir, self.rows)

    def run_epoch(self, epoch: int, log: RunLog) -> None:
        """One epoch: fresh episodes, its batches (collect -> store -> update), then evaluate
        -> checkpoint -> log. The populations take the epochs in turn."""
        population = self.populations[epoch % len(self.populations)]
        population.collector.reset()
        stats = EpochStats(agents=population.agents)
        chunks = []
        for _ in range(self.derived.batches_per_epoch):
            batch = self.collect(population)
            stats.add_batch(batch)
            chunks.append(self.store(population, batch))
            if len(population.buffer) >= self.config.warmup_steps * self.derived.worlds:
                self.update(stats)
            log.batch()
        held = self.store_held(population)
        if held is not None:
            chunks.append(held)
        scores = self.evaluate(epoch)
        wall = self.wall_before + time.perf_counter() - self.started
        self.rows.append({**stats.row(epoch, self.learner.updates, self.total_frames, wall),
                          **scores})  # fmt: skip
        self.checkpoint(epoch, chunks, wall)
        best = best_row(self.rows)
        log.epoch(self.rows, best_epoch=best["epoch"] if best else math.nan)

    # -- the steps ----------------------------------------------------------------------------

    def collect(self, population: Population) -> TensorDictBase:
        """The population's next batch of `update_every` env steps; every population's noise
        anneals by its frames (one noise schedule over the run's frames, whichever population
        collected them)."""
        batch = population.next_batch()
        for each in self.populations:
            each.noise.step(batch.numel())
        return batch

    def store(self, population: Population, batch: TensorDictBase) -> TensorDictBase:
        """Add the batch's transitions (scaled rewards, the goal's value; n-step ones with
        `n_step` > 1, which hold a batch's last n - 1 steps until the next) to the
        population's replay buffer; returns them on the CPU for the epoch's replay chunk."""
        config = self.config
        steps = builders.learning_steps(
            batch,
            config.reward_scale,
            config.reward_offset,
            config.critic,
            goal_value=self.derived.goal_value,
        )
        self.total_frames += steps.numel()
        if population.returns is not None:
            steps = population.returns.push(steps.reshape(-1, steps.shape[-1]))
        return self._keep(population, steps.reshape(-1))

    def store_held(self, population: Population) -> TensorDictBase | None:
        """The steps the n-step window still holds at the end of an epoch (where the
        collector starts fresh episodes), as transitions cut at the last step held."""
        if population.returns is None:
            return None
        held = population.returns.flush()
        return None if held is None else self._keep(population, held.reshape(-1))

    @staticmethod
    def _keep(population: Population, transitions: TensorDictBase) -> TensorDictBase:
        population.buffer.extend(transitions)
        return transitions.cpu()

    def update(self, stats: EpochStats) -> None:
        """`updates_per_batch` DDPG updates, then the new weights to remote collectors.

        Every population that has collected takes its turn, update by update (by the run's
        update count), so the actor never follows one population for a whole epoch.
        """
        ready = [p.buffer for p in self.populations if len(p.buffer) > 0]
        for _ in range(self.derived.updates_per_batch):
            sample = ready[self.learner.updates % len(ready)].sample()
            stats.add_update(self.learner.update(sample))
        self.sync_weights()

    def sync_weights(self) -> None:
        """Push the actor's weights to the collectors that run outside this process (local
        collectors share the actor itself)."""
        for population in self.populations:
            if population.remote:
                population.collector.update_policy_weights_()

    def evaluate(self, epoch: int) -> dict[str, float]:
        """The actor without noise on held-out episodes when `epoch` is due (`eval_every`,
        and always the last epoch), else NaN scores; keeps the training generators as they
        were ([`evaluate_actor`][flockzoo.training.selection.evaluate_actor])."""
        if not due(self.config, epoch):
            return no_evaluation()
        return evaluate_actor(self.config, self.actor)

    def checkpoint(self, epoch: int, chunks: list[TensorDictBase], wall: float) -> None:
        """Save the epoch: its replay chunk first, then the checkpoint that refers to it,
        then `best.pt` when this epoch's evaluation beats every earlier one.

        The chunk goes first so that a checkpoint never exists without the replay it
        resumes from.
        """
        chunk = tensordict.cat(chunks) if len(chunks) > 1 else chunks[0]
        save_chunk(epoch_file(self.run_dir / "buffer", epoch), epoch, chunk)
        state: dict[str, Any] = {
            **self.learner.state_dict(),  # the four networks, optim_actor, optim_critic
            "noise": [p.noise.state_dict() for p in self.populations],
            "updates": self.learner.updates,
            "frames": self.total_frames,
            "wall_time": wall,
            "rng": rng_state(self.populations),
            "rows": self.rows,
        }
        save_checkpoint(self.run_dir, epoch, self.config, state)
        if best_row(self.rows) is self.rows[-1]:
            write_best(self.run_dir, self.config, self.rows[-1], state["actor"])

    def shutdown(self, quiet: bool) -> None:
        """Stop every collector (worker processes, Ray actors). `quiet`: after Ctrl-C, a
        failing shutdown is ignored, so that it cannot hide the interrupt."""
        for population in self.populations:
            try:
                population.collector.shutdown()
            except Exception:
                if not quiet:
                    raise
