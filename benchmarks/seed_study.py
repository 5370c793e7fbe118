"""The default recipe on many training seeds: does it learn on every seed?

    python benchmarks/seed_study.py --seeds 0 1 2 3 4 --out runs/seed_study [--epochs 5]
    python benchmarks/seed_study.py --table --out runs/seed_study     # markdown of all seeds
    python benchmarks/seed_study.py --rescore --seeds 9 --out runs/seed_study  # after --resume

Each seed runs ``flockzoo train --agents 9 --epochs E --seed S`` (the default recipe: shared
actor, per-robot local critic, evaluation after every epoch, best checkpoint kept), then scores
the best and the last checkpoint deterministically on episodes no training run or checkpoint
selection saw (``--test-seed``, default 2,000,000,000; training selects ``best`` on its own
``eval_seed`` episodes, so scoring it there would flatter it). One ``result.json`` per seed;
``--table`` prints the table of docs/results.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

from flockzoo.evaluation import evaluate
from flockzoo.training import TrainConfig, train
from flockzoo.training.policy import as_policy, load_actor


def score(run: Path, which: str, episodes: int, seed: int) -> dict[str, float]:
    """Deterministic evaluation of ``run:which`` on ``episodes`` episodes from ``seed``."""
    config, actor = load_actor(f"{run}:{which}")
    summary = evaluate(
        as_policy(actor),
        episodes=episodes,
        seed=seed,
        n_agents=config.agents,
        scenario=config.scenario,
        max_cycles=config.max_cycles,
        **config.flock_options(),
    ).summary()
    return {
        "success": summary["success_rate"],
        "time_to_goal": summary["navigation_time"],
        "contacts": summary["collisions_per_robot_minute"],
        "reward": summary["reward"],
    }


def run_seed(seed: int, out: Path, epochs: int, episodes: int, test_seed: int) -> dict:
    run = out / f"seed_{seed}"
    train(
        TrainConfig(
            agents=9, epochs=epochs, seed=seed, out=str(run), algorithm="ddpg", lr_actor=3e-4
        )
    )
    return rescore(run, episodes, test_seed)


def rescore(run: Path, episodes: int, test_seed: int) -> dict:
    """Score a finished (or extended: ``flockzoo train --resume RUN --epochs N``) run again."""
    config = TrainConfig.from_json((run / "config.json").read_text())
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    best = json.loads((run / "best.json").read_text())
    record = {
        "seed": config.seed,
        "epochs": len(rows),
        "wall_s": float(rows[-1]["wall_time"]),
        "best_epoch": best["epoch"],
        "best": score(run, "best", episodes, test_seed),
        "last": score(run, "last", episodes, test_seed),
        "train_reward_last": float(rows[-1]["reward"]),
    }
    (run / "result.json").write_text(json.dumps(record, indent=2))
    return record


def table(out: Path) -> str:
    rows = sorted(
        (json.loads(p.read_text()) for p in out.glob("seed_*/result.json")),
        key=lambda r: r["seed"],
    )

    def fmt(x: float, digits: int = 2) -> str:
        return "–" if not math.isfinite(x) else f"{x:.{digits}f}"

    lines = [
        "| seed | epochs | last: success | best epoch | best: success | best: time to goal [s] | "
        "best: contacts / robot-min | best: reward / step | wall [s] |",
        "|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        b, last = r["best"], r["last"]
        lines.append(
            f"| {r['seed']} | {r['epochs']} | {fmt(last['success'])} | {r['best_epoch']} | "
            f"{fmt(b['success'])} | "
            f"{fmt(b['time_to_goal'], 1)} | {fmt(b['contacts'])} | {fmt(b['reward'], 1)} | "
            f"{r['wall_s']:.0f} |"
        )
    good = sum(r["best"]["success"] >= 0.9 for r in rows)
    lines.append(f"\n{good} of {len(rows)} seeds reach success >= 0.9 with the best checkpoint.")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=8, help="test episodes per checkpoint")
    parser.add_argument("--test-seed", type=int, default=2_000_000_000)
    parser.add_argument("--out", default="runs/seed_study")
    parser.add_argument("--table", action="store_true", help="print the table and stop")
    parser.add_argument(
        "--rescore", action="store_true", help="score the seeds' existing runs again, no training"
    )
    args = parser.parse_args()
    out = Path(args.out)
    if args.table:
        print(table(out))
        return
    for seed in args.seeds:
        if args.rescore:
            record = rescore(out / f"seed_{seed}", args.episodes, args.test_seed)
        else:
            record = run_seed(seed, out, args.epochs, args.episodes, args.test_seed)
        print(json.dumps(record))


if __name__ == "__main__":
    main()
