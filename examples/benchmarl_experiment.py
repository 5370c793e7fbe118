"""A BenchMARL algorithm trains 9 flockzoo robots with BenchMARL's own experiment runner.

What it shows: flockzoo as a BenchMARL task. ``FlockzooTask.FLOCKING.get_task({...})`` is the
task (its options: ``flockzoo.integrations.benchmarl.FlockzooTaskConfig``); the algorithm,
model and experiment configs are BenchMARL's own, loaded from its YAML defaults and changed in
a few fields (budget, discount, learning rate); ``benchmarl.experiment.Experiment(...).run()``
trains. The trained policy is then scored by flockzoo's evaluation harness, deterministic
episodes on the batched core, the same scoring ``flockzoo evaluate`` gives a DDPG run.

Needs BenchMARL (docs/benchmarl.md)::

    pip install "flockzoo[benchmarl]" && pip install --no-deps benchmarl==1.5.2

Run it::

    python examples/benchmarl_experiment.py --out runs/examples     # MAPPO, 20,000 frames
    python examples/benchmarl_experiment.py --algorithm maddpg --frames 10000
    python examples/benchmarl_experiment.py --tiny --out /tmp/ex      # 300 frames: seconds

BenchMARL writes its experiment folder (CSV logs under ``scalars/``) into ``--out``. The last
line printed is the evaluation summary as ``key=value`` pairs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

# flockzoo's module first: it lets BenchMARL 1.5.2 import under torchrl >= 0.14.
from flockzoo.integrations.benchmarl import ALGORITHMS, FlockzooTask, as_policy

from benchmarl.experiment import Experiment, ExperimentConfig  # isort: skip
from benchmarl.models import MlpConfig  # isort: skip

from flockzoo.evaluation import evaluate


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", default="mappo", choices=sorted(ALGORITHMS))
    parser.add_argument("--agents", type=int, default=9, help="robots in the flock")
    parser.add_argument("--scenario", default="open", help="registered name or GeoJSON file")
    parser.add_argument("--frames", type=int, default=20_000, help="collected frames")
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--episodes", type=int, default=4, help="evaluation episodes")
    parser.add_argument("--tiny", action="store_true", help="300 frames, 50-step episodes")
    parser.add_argument("--out", default="runs/examples", help="folder for BenchMARL's logs")
    args = parser.parse_args(argv)
    args.max_cycles = 50 if args.tiny else 1000
    if args.tiny:
        args.frames, args.episodes = 300, 2
    return args


def experiment_config(args: argparse.Namespace) -> ExperimentConfig:
    """BenchMARL's default experiment config, resized for a short CPU run."""
    config = ExperimentConfig.get_from_yaml()
    batch = 100 if args.tiny else 1000
    config.max_n_frames = args.frames
    config.gamma, config.lr = 0.9, 3e-4  # flockzoo's DDPG settings (docs/benchmarl.md)
    config.on_policy_collected_frames_per_batch = batch
    config.off_policy_collected_frames_per_batch = batch
    config.on_policy_n_envs_per_worker = config.off_policy_n_envs_per_worker = (
        2 if args.tiny else 10
    )
    config.on_policy_minibatch_size = batch // 2
    config.on_policy_n_minibatch_iters = 6  # 3 passes over each batch
    config.off_policy_n_optimizer_steps = batch // 4  # 128-transition batches, 32 per frame
    config.off_policy_train_batch_size = 128
    config.evaluation = False  # scored below by flockzoo's harness instead
    config.loggers, config.render, config.create_json = ["csv"], False, False
    config.save_folder = str(Path(args.out).resolve())
    return config


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    task = FlockzooTask.FLOCKING.get_task(
        {"n_agents": args.agents, "scenario": args.scenario, "max_cycles": args.max_cycles}
    )
    experiment = Experiment(
        task=task,
        algorithm_config=ALGORITHMS[args.algorithm].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=args.seed,
        config=experiment_config(args),
    )
    experiment.run()
    print(f"{args.algorithm}: {experiment.total_frames} frames; logs in {experiment.folder_name}")

    summary = evaluate(
        as_policy(experiment),
        n_agents=args.agents,
        scenario=args.scenario,
        episodes=args.episodes,
        seed=100_000 + args.seed,
        max_cycles=args.max_cycles,
    ).summary()
    keys = ("reward", "alignment", "polarization", "success_rate", "navigation_time", "episodes")
    print(" ".join(f"{k}={summary[k]:.4g}" for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
