"""Deterministic evaluation during training and the run's best checkpoint.

After every `eval_every`-th epoch (and the last) the trainer runs the actor alone, without
its exploration noise, through [`flockzoo.evaluation.evaluate`][flockzoo.evaluation.evaluate] (the
rollout behind `flockzoo evaluate`) on `eval_episodes` held-out episodes seeded with `eval_seed`, on
the run's `max_cycles` and env options, once per population (every scenario of
`scenario` and `scenario_mix` at every population size). The pooled episodes give the
epoch's [`EVAL_COLUMNS`][flockzoo.training.selection.EVAL_COLUMNS]. A procedural scenario is
evaluated on the map of the run's own `scenario_seed` (the training map); held-out maps are seeds
from
[`flockzoo.scenarios.procedural.EVAL_SEED_START`][flockzoo.scenarios.procedural.EVAL_SEED_START] on,
for `flockzoo evaluate`.

The best epoch is the argmax of [`rank`][flockzoo.training.selection.rank] over the evaluated rows:
higher `eval_success`, then lower `eval_time_to_goal` (no success counts as the slowest), then fewer
`eval_contacts`, then higher `eval_reward`; on a full tie the earlier epoch stays. Its actor
is written to `checkpoints/best.pt` (the checkpoint format of
[`flockzoo.training.checkpoint`][flockzoo.training.checkpoint]) with a `best.json` summary in the
run folder. The best epoch is a function of the rows a checkpoint holds, so a resumed run finds it
again, and `best.pt` can always be rebuilt from that epoch's checkpoint
([`sync_best`][flockzoo.training.selection.sync_best]).

Evaluation uses its own generators (a separate core, reset with `eval_seed`) and restores
the global torch and Python generators afterwards, so it leaves training bit-identical
to a run that never evaluated and resume stays exact.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from flockzoo.training.checkpoint import (
    CheckpointError,
    atomic_write,
    epoch_file,
    load_checkpoint,
    write_record,
)
from flockzoo.training.config import TrainConfig
from flockzoo.training.resolve import BEST_NAME, best_file

if TYPE_CHECKING:  # the train extra: this module imports no TensorDict at run time
    from tensordict.nn import TensorDictModule

EVAL_COLUMNS = ("eval_success", "eval_time_to_goal", "eval_contacts", "eval_reward")
"""Per-epoch evaluation metrics (NaN in epochs without an evaluation): `eval_success`, the
share of evaluation episodes that reached the goal; `eval_time_to_goal` [s], mean over the
successful ones (NaN if none); `eval_contacts`, contact events (contacts that start) per
robot-minute; `eval_reward`, mean team reward per step. The same definitions as `flockzoo
evaluate`'s `success_rate`, `navigation_time`, `contact_events_per_robot_minute` and
`reward`."""
ORDER = (
    "higher eval_success, then lower eval_time_to_goal, then fewer eval_contacts, then higher "
    "eval_reward; ties keep the earlier epoch"
)


def due(config: TrainConfig, epoch: int) -> bool:
    """Whether `epoch` ends with an evaluation: every `eval_every`-th and the last."""
    if not config.eval_every:
        return False
    return (epoch + 1) % config.eval_every == 0 or epoch == config.epochs - 1


@contextlib.contextmanager
def _global_generators_kept(device: str) -> Iterator[None]:
    """Restore torch's and Python's global generators after the block (flockzoo never draws
    from NumPy's global one)."""
    state = torch.get_rng_state(), random.getstate()
    cuda = torch.cuda.get_rng_state_all() if device.startswith("cuda") else None
    try:
        yield
    finally:
        torch.set_rng_state(state[0])
        random.setstate(state[1])
        if cuda is not None:
            torch.cuda.set_rng_state_all(cuda)


def evaluate_actor(config: TrainConfig, actor: TensorDictModule) -> dict[str, float]:
    """The [`EVAL_COLUMNS`][flockzoo.training.selection.EVAL_COLUMNS] of `actor` (noise-free, no
    gradients) on the run's task: `eval_episodes` episodes per population (scenario and size),
    pooled."""
    from flockzoo.evaluation.episodes import EvalResult, evaluate
    from flockzoo.scenarios import fixed_map_options
    from flockzoo.training.policy import as_policy

    policy = as_policy(actor)
    records: list[dict[str, float]] = []
    was_training = actor.training
    actor.eval()
    try:
        with _global_generators_kept(config.device), torch.no_grad():
            for scenario, agents in config.populations:
                result = evaluate(
                    policy,
                    n_agents=agents,
                    scenario=scenario,
                    episodes=config.eval_episodes,
                    seed=config.eval_seed,
                    max_cycles=config.max_cycles,
                    device=config.device,
                    **fixed_map_options(scenario, config.eval_flock_options()),
                )
                records.extend(result.records)
    finally:
        actor.train(was_training)
    summary = EvalResult(records).summary()
    return {
        "eval_success": summary["success_rate"],
        "eval_time_to_goal": summary["navigation_time"],
        "eval_contacts": summary["contact_events_per_robot_minute"],
        "eval_reward": summary["reward"],
    }


def no_evaluation() -> dict[str, float]:
    return dict.fromkeys(EVAL_COLUMNS, math.nan)


def rank(row: dict[str, float]) -> tuple[float, float, float, float]:
    """Sort key of an evaluated row (larger is better), in the documented `ORDER`."""

    def finite(value: float, worst: float) -> float:
        return value if math.isfinite(value) else worst

    return (
        finite(row["eval_success"], -math.inf),
        -finite(row["eval_time_to_goal"], math.inf),
        -finite(row["eval_contacts"], math.inf),
        finite(row["eval_reward"], -math.inf),
    )


def evaluated(row: dict[str, float]) -> bool:
    return math.isfinite(row.get("eval_success", math.nan))


def best_row(rows: Sequence[dict[str, float]]) -> dict[str, float] | None:
    """The best evaluated row (the first of equals), or None when none was evaluated."""
    best = None
    for row in rows:
        if evaluated(row) and (best is None or rank(row) > rank(best)):
            best = row
    return best


def write_best(run: Path, config: TrainConfig, row: dict[str, float], actor_state: dict) -> None:
    """`checkpoints/best.pt` (actor weights, config, epoch, its evaluation) and
    `best.json`."""
    epoch = int(row["epoch"])
    metrics = {k: float(row[k]) for k in EVAL_COLUMNS}
    payload = {
        "epoch": epoch,
        "config": config.to_json(),
        "state": {"actor": actor_state, "eval": metrics},
    }
    write_record(best_file(run), "checkpoint", payload)
    summary: dict[str, Any] = {
        "epoch": epoch,
        "checkpoint": f"checkpoints/{BEST_NAME}",
        **{k: (v if math.isfinite(v) else None) for k, v in metrics.items()},
        "eval_episodes": config.eval_episodes,
        "eval_seed": config.eval_seed,
        "population_sizes": list(config.population_sizes),
        "scenario": config.scenario,
        "scenarios": list(config.scenarios),
        "max_cycles": config.max_cycles,
        "order": ORDER,
    }
    text = json.dumps(summary, indent=2) + "\n"
    atomic_write(Path(run) / "best.json", lambda handle: handle.write(text.encode()))


def _saved_best(run: Path) -> tuple[int, dict] | None:
    """The epoch and evaluation `best.pt` holds, or None when there is none; a damaged or
    foreign one raises [`CheckpointError`][flockzoo.training.CheckpointError] (it is never silently
    replaced)."""
    path = best_file(run)
    if not path.exists():
        return None
    try:
        payload = load_checkpoint(path)
    except CheckpointError as error:
        raise CheckpointError(
            f"{error}. The best checkpoint is rebuilt from the epoch checkpoints: delete {path} "
            "(and best.json) and resume again"
        ) from error
    return payload["epoch"], payload["state"].get("eval")


def sync_best(run: Path, config: TrainConfig, rows: Sequence[dict[str, float]]) -> None:
    """Make `best.pt` / `best.json` hold the best of `rows`, rebuilding them from that
    epoch's checkpoint when they are missing or stale (a run stopped between an epoch's
    checkpoint and its best file); removes them when no row was evaluated. A damaged
    `best.pt` raises [`CheckpointError`][flockzoo.training.CheckpointError] before anything is
    written."""
    best = best_row(rows)
    if best is None:
        best_file(run).unlink(missing_ok=True)
        (Path(run) / "best.json").unlink(missing_ok=True)
        return
    epoch = int(best["epoch"])
    metrics = {k: float(best[k]) for k in EVAL_COLUMNS}
    saved = _saved_best(run)
    if saved is not None and (Path(run) / "best.json").is_file():
        epoch_saved, eval_saved = saved
        same = epoch_saved == epoch and isinstance(eval_saved, dict)
        if (
            same
            and eval_saved.keys() == metrics.keys()
            and all(_same(eval_saved[k], v) for k, v in metrics.items())
        ):
            return
    source = epoch_file(Path(run) / "checkpoints", epoch)
    actor = load_checkpoint(source)["state"].get("actor")
    if not isinstance(actor, dict):
        raise CheckpointError(f"checkpoint {source} holds no actor to rebuild {BEST_NAME} from")
    write_best(run, config, best, actor)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))
