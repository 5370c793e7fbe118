"""flockzoo's own DDPG-family trainer from Python: configure, train, read the per-epoch rows,
evaluate.

What it shows: the Python API behind ``flockzoo train``. One frozen
:class:`flockzoo.training.TrainConfig` holds every setting (its fields are the CLI flags;
``docs/training.md``), :func:`flockzoo.training.train` runs the loop (batched TorchRL env,
shared MLP actor, centralized per-robot critic, flockzoo's TD3 update (DDPG with twin critics,
target smoothing and delayed actor steps; ``algorithm="ddpg"`` for the paper's plain DDPG)
with target networks, replay buffer) and writes the run folder (``config.json``,
``metrics.csv``, ``reward.png``, ``q_value.png``, one checkpoint per epoch). The trained actor
is then loaded back from the folder (``flockzoo.training.policy.load_actor``) and evaluated
without exploration noise on fresh seeds, next to the zero-action (wild motion) baseline.

Run it::

    python examples/train_ddpg.py --out runs/examples    # the paper's n = 9 run: 50 x 1,000
                                                         # steps, about 13 min on 2 CPU cores
    python examples/train_ddpg.py --epochs 8 --out runs/examples         # the curve's start
    python examples/train_ddpg.py --tiny --out /tmp/ex   # 2 epochs x 50 steps: seconds

The run folder is ``--out``/ddpg_n{agents}; an existing one is never overwritten: continue it
with ``--resume`` (which trains with the folder's own ``config.json``). The last lines printed
are ``key=value`` summaries (final epoch, evaluation).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from flockzoo.baselines import make_policy
from flockzoo.evaluation import evaluate
from flockzoo.training import CheckpointError, TrainConfig, train
from flockzoo.training.policy import as_policy, load_actor

SHOWN = ("epoch", "reward", "q_value", "critic_loss", "alignment", "train_success", "wall_time")
"""Columns of metrics.csv printed per epoch (the CSV has more: docs/training.md)."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=9, help="robots per world")
    parser.add_argument("--scenario", default="open", help="registered name or GeoJSON file")
    parser.add_argument("--epochs", type=int, default=None, help="training epochs (paper: 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the run")
    parser.add_argument("--eval-episodes", type=int, default=None, help="evaluation episodes")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in the folder, with its own config.json (other flags ignored)",
    )
    parser.add_argument("--tiny", action="store_true", help="2 epochs of 50 steps: seconds")
    parser.add_argument("--out", default="runs/examples", help="parent of the run folder")
    return parser.parse_args(argv)


def make_config(args: argparse.Namespace) -> TrainConfig:
    """The paper's settings at ``--agents`` robots, or a seconds-long budget with ``--tiny``."""
    run = str(Path(args.out) / f"ddpg_n{args.agents}")
    common = dict(agents=args.agents, scenario=args.scenario, seed=args.seed, out=run)
    if args.tiny:
        # 50-step episodes and epochs: the first update comes after 25 steps, then 25 updates
        # per 25 collected steps (one per step, as in the paper).
        return TrainConfig(
            **common,
            epochs=args.epochs or 2,
            steps_per_epoch=50,
            max_cycles=50,
            update_every=25,
            warmup_steps=25,
            progress=False,
        )
    return TrainConfig(**common, epochs=args.epochs or 50)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    config = make_config(args)
    print(f"training {config.agents} robots on {config.scenario!r} into {config.out}")
    try:
        result = train(config, resume=config.out if args.resume else None)
    except CheckpointError as error:  # an existing run folder, or a broken one
        print(f"cannot train: {error} (in this example: the --resume flag)")
        return 2

    print(" ".join(f"{k:>12}" for k in SHOWN))
    for row in result.rows:
        print(" ".join(f"{row[k]:12.4g}" for k in SHOWN))
    last = result.rows[-1]
    print("final " + " ".join(f"{k}={last[k]:.4g}" for k in ("reward", "q_value", "alignment")))
    print(f"run folder: {sorted(p.name for p in result.run.iterdir())}")

    # Evaluation: the actor alone (no exploration noise), on seeds training never saw.
    episodes = args.eval_episodes or (1 if args.tiny else 8)
    max_cycles = config.max_cycles if args.tiny else 1000
    _, actor = load_actor(result.run)
    policies = {"learned": as_policy(actor), "zero": make_policy("zero")}
    for name, policy in policies.items():
        summary = evaluate(
            policy,
            n_agents=config.agents,
            scenario=config.scenario,
            episodes=episodes,
            seed=10_000 + args.seed,
            max_cycles=max_cycles,
            **config.env_options,
        ).summary()
        keys = ("reward", "alignment", "success_rate", "collisions_per_robot_minute")
        print(f"eval policy={name} " + " ".join(f"{k}={summary[k]:.4g}" for k in keys))
    return 0 if math.isfinite(last["reward"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
