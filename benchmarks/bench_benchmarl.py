"""BenchMARL's algorithms against flockzoo's own DDPG at n = 9 on "open" (docs/benchmarl.md).

Every learner gets the same budget of collected frames (env steps x worlds), the same training
seeds, the same learning reward ((r - 100) * 0.01, what ``flockzoo train`` learns from),
discount 0.9 and Adam lr 3e-4, and every final policy is scored the same way: deterministic
episodes of :func:`flockzoo.evaluation.evaluate` (9 robots, "open", 1,000 steps, evaluation
seeds disjoint from training). A zero-action row (wild motion, no learning) is the floor.

BenchMARL runs with its own :class:`benchmarl.experiment.Experiment` and default MLP models;
the settings changed from BenchMARL's defaults are in :func:`benchmarl_overrides`.
flockzoo's DDPG is ``flockzoo train --agents 9 --epochs E --steps-per-epoch 1000`` (one world,
so frames = env steps), called through :func:`flockzoo.cli.main`.

Run (background, as for the docs table)::

    nohup nice -n 10 python benchmarks/bench_benchmarl.py --frames 20000 --seeds 0 \
        --out runs/bench_benchmarl > runs/bench_benchmarl.log 2>&1 &

Writes ``results.csv`` (one row per learner and seed, appended as each finishes) and
``table.md`` (means over seeds) in ``--out``. ``--tiny`` is a seconds-long smoke run.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import torch

from flockzoo.evaluation import evaluate
from flockzoo.evaluation.stats import mean_ci95

N_AGENTS = 9
SCENARIO = "open"
ALGORITHMS = ("maddpg", "iddpg", "mappo", "ippo", "masac")
LEARNERS = ("ddpg", *ALGORITHMS, "zero")
COLUMNS = (
    "learner",
    "seed",
    "frames",
    "train_s",
    "reward",
    "alignment",
    "success_rate",
    "navigation_time",
    "collisions_per_robot_minute",
    "episodes",
)
Policy = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def benchmarl_overrides(frames: int, max_cycles: int, tiny: bool) -> dict[str, object]:
    """The ExperimentConfig fields changed from BenchMARL's defaults, and why.

    * budget: ``max_n_frames = frames``; batches of 1,000 (off-policy) and 2,000 (on-policy)
      frames from 10 worlds, so that a 20k-frame run has 20 and 10 iterations (BenchMARL's
      6,000-frame batches would give 3);
    * updates: off-policy 250 updates of 128 transitions per 1,000 frames, i.e. 32 sampled
      transitions per collected frame as in ``flockzoo train`` (1 update of 32 per step);
      on-policy 3 passes of 400-frame minibatches over each batch (BenchMARL's own ratio);
    * ``gamma = 0.9``, ``lr = 3e-4``: flockzoo's DDPG settings (BenchMARL's 0.99 and 5e-5 are
      tuned for millions of frames);
    * BenchMARL's own evaluation is off: every policy is scored by :func:`score` instead.
    """
    off_batch, on_batch, envs = (100, 100, 2) if tiny else (1000, 2000, 10)
    return {
        "max_n_frames": frames,
        "gamma": 0.9,
        "lr": 3e-4,
        "off_policy_collected_frames_per_batch": off_batch,
        "off_policy_n_envs_per_worker": envs,
        "off_policy_n_optimizer_steps": off_batch * 32 // 128,
        "off_policy_train_batch_size": 128,
        "on_policy_collected_frames_per_batch": on_batch,
        "on_policy_n_envs_per_worker": envs,
        "on_policy_minibatch_size": min(400, on_batch // 2),
        "on_policy_n_minibatch_iters": 3 * on_batch // min(400, on_batch // 2),
        "evaluation": False,
        "create_json": False,
        "checkpoint_at_end": False,
    }


def train_benchmarl(
    algorithm: str, seed: int, frames: int, max_cycles: int, out: Path, tiny: bool
) -> Policy:
    """Train one BenchMARL algorithm; its deterministic policy."""
    from flockzoo.integrations import benchmarl as bm

    overrides = benchmarl_overrides(frames, max_cycles, tiny)
    task = bm.FlockzooTask.FLOCKING.get_task(
        # arrival paid as in flockzoo train: the value of the cap for the learners' gamma
        {"n_agents": N_AGENTS, "scenario": SCENARIO, "max_cycles": max_cycles,
         "gamma": overrides["gamma"]}
    )  # fmt: skip
    folder = out / "benchmarl"
    folder.mkdir(parents=True, exist_ok=True)
    config = bm.experiment_config(**overrides, save_folder=str(folder))
    experiment = bm.make_experiment(algorithm, task, seed=seed, config=config)
    experiment.run()
    if experiment.total_frames != frames:
        raise RuntimeError(f"{algorithm} collected {experiment.total_frames} frames, not {frames}")
    return bm.as_policy(experiment)


def train_ddpg(seed: int, frames: int, max_cycles: int, out: Path, tiny: bool) -> Policy:
    """``flockzoo train`` with its defaults at n = 9; the trained actor as a policy."""
    from flockzoo.cli import main
    from flockzoo.training.policy import as_policy, load_actor

    steps = 100 if tiny else 1000
    if frames % steps:
        raise ValueError(f"frames ({frames}) must be a multiple of steps per epoch ({steps})")
    run = out / "ddpg" / f"seed{seed}"
    argv = [
        "train",
        "--agents",
        str(N_AGENTS),
        "--scenario",
        SCENARIO,
        "--max-cycles",
        str(max_cycles),
        "--epochs",
        str(frames // steps),
        "--steps-per-epoch",
        str(steps),
        "--seed",
        str(seed),
        "--out",
        str(run),
        # the final policy, as for every BenchMARL learner: no evaluation during training
        # and no best-epoch selection (both would spend frames the others do not see)
        "--eval-every",
        "0",
        "--algorithm",
        "ddpg",
        "--lr-actor",
        "0.0003",
    ]
    if main(argv) != 0:
        raise RuntimeError(f"flockzoo {' '.join(argv)} failed")
    _, actor = load_actor(run)
    return as_policy(actor)


def zero_policy(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """Action 0: wild motion and the neighbour law alone (no learning)."""
    return torch.zeros(*obs.shape[:-1], 2)


def score(policy: Policy, seed: int, episodes: int, max_cycles: int) -> dict[str, float]:
    """The flockzoo evaluation every learner gets (seeds far from the training seeds)."""
    summary = evaluate(
        policy,
        n_agents=N_AGENTS,
        scenario=SCENARIO,
        episodes=episodes,
        seed=100_000 + seed,
        max_cycles=max_cycles,
    ).summary()
    return {key: summary[key] for key in COLUMNS[4:]}


def table(rows: list[dict[str, str]]) -> str:
    """Markdown table per learner, in LEARNERS order: mean over seeds +- the 95 % half-width
    (Student t over the per-seed means; time to goal over the seeds with a success)."""
    lines = [
        "| learner | seeds | frames | train wall [s] | success rate | time to goal [s] "
        "| contacts / robot-min | reward / step | alignment |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def cell(values: list[float], digits: int) -> str:
        mean, half, m = mean_ci95(values)
        if m == 0:
            return "-"
        text = f"{mean:.{digits}f}"
        return text if math.isnan(half) else f"{text} ± {half:.{digits}f}"

    for learner in LEARNERS:
        mine = [r for r in rows if r["learner"] == learner]
        if not mine:
            continue
        column = {key: [float(r[key]) for r in mine] for key in COLUMNS[3:-1]}
        lines.append(
            f"| {learner} | {len(mine)} | {mine[0]['frames']} "
            f"| {mean_ci95(column['train_s'])[0]:.0f} | {cell(column['success_rate'], 2)} "
            f"| {cell(column['navigation_time'], 1)} "
            f"| {cell(column['collisions_per_robot_minute'], 2)} | {cell(column['reward'], 1)} "
            f"| {cell(column['alignment'], 3)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000, help="collected frames per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    parser.add_argument("--episodes", type=int, default=8, help="evaluation episodes per run")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_benchmarl"))
    parser.add_argument("--tiny", action="store_true", help="seconds-long smoke run")
    parser.add_argument(
        "--table", action="store_true", help="only rebuild table.md from results.csv"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    frames, max_cycles, episodes = (200, 50, 2) if args.tiny else (args.frames, 1000, args.episodes)
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / "results.csv"
    rows = list(csv.DictReader(results.open())) if results.exists() else []
    done = {(r["learner"], r["seed"]) for r in rows}
    if args.table:
        args.seeds = sorted({int(r["seed"]) for r in rows})

    for seed in [] if args.table else args.seeds:
        for learner in args.learners:
            if (learner, str(seed)) in done:
                continue  # resume a partly finished table
            start = time.perf_counter()
            if learner == "ddpg":
                policy = train_ddpg(seed, frames, max_cycles, args.out, args.tiny)
            elif learner == "zero":
                policy = zero_policy
            else:
                policy = train_benchmarl(learner, seed, frames, max_cycles, args.out, args.tiny)
            train_s = time.perf_counter() - start
            row = {"learner": learner, "seed": seed, "frames": 0 if learner == "zero" else frames}
            row |= {"train_s": round(train_s, 1), **score(policy, seed, episodes, max_cycles)}
            print(row, flush=True)
            new = not results.exists()
            with results.open("a", newline="") as stream:
                writer = csv.DictWriter(stream, fieldnames=COLUMNS)
                if new:
                    writer.writeheader()
                writer.writerow(row)
            rows.append({k: str(v) for k, v in row.items()})
    # The table covers the learners and seeds asked for (results.csv may hold more).
    asked = [r for r in rows if r["learner"] in args.learners and int(r["seed"]) in args.seeds]
    (args.out / "table.md").write_text(table(asked))
    print(table(asked))


if __name__ == "__main__":
    main()
