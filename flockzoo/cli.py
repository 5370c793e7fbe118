"""``flockzoo`` command line: ``flockzoo rollout`` runs a scripted flock and records it.

``rollout`` is the quickest look at the simulator: one episode of the default scenario driven
by a scripted policy, a metrics table on stdout, and a GIF plus a CSV of per-step metrics in
the output folder.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _rollout(args: argparse.Namespace) -> int:
    import flockzoo
    from flockzoo.baselines import POLICIES
    from flockzoo.render import save_gif

    policy = POLICIES[args.policy]
    env = flockzoo.parallel_env(
        args.agents, args.scenario, max_cycles=args.steps, render_mode="rgb_array"
    )
    obs, _ = env.reset(seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    layout = env.core.layout
    frames = [env.render()]
    rows: list[dict[str, float]] = []
    returns = 0.0
    start = time.perf_counter()
    try:
        from tqdm import tqdm

        progress = tqdm(total=args.steps, desc=f"rollout {args.policy}", unit="step")
    except ImportError:  # tqdm is optional; plain output then
        progress = None
    while env.agents:
        stacked = np.stack([obs[a] for a in env.agents])
        actions = dict(zip(env.agents, policy(stacked, layout), strict=True))
        obs, rewards, _, _, infos = env.step(actions)
        info = next(iter(infos.values()))
        returns += float(np.mean(list(rewards.values())))
        rows.append(
            {"step": len(rows) + 1, "reward": float(np.mean(list(rewards.values()))), **info}
        )
        if len(rows) % args.frame_every == 0 or not env.agents:
            frames.append(env.render())
        if progress is not None:
            progress.update(1)
    if progress is not None:
        progress.close()
    elapsed = time.perf_counter() - start

    with open(out / "metrics.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    gif = save_gif(frames, out / "rollout.gif", fps=10)
    last = rows[-1]
    print(f"scenario={args.scenario} agents={args.agents} policy={args.policy} seed={args.seed}")
    print(f"steps={len(rows)} wall={elapsed:.2f}s ({len(rows) / elapsed:.0f} steps/s)")
    print(f"{'metric':<20}{'final':>12}{'mean':>12}")
    for key in (
        "reward",
        "alignment",
        "polarization",
        "cohesion",
        "group_area",
        "min_distance",
        "robot_collisions",
        "wall_collisions",
        "progress",
        "distance_travelled",
    ):
        mean = float(np.mean([r[key] for r in rows]))
        print(f"{key:<20}{last[key]:>12.3f}{mean:>12.3f}")
    print(
        f"goal_reached={bool(last['goal_reached'])} time={last['time']:.1f}s return={returns:.1f}"
    )
    print(f"wrote {gif} and {out / 'metrics.csv'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flockzoo", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    roll = sub.add_parser("rollout", help="run one scripted episode, print metrics, write a GIF")
    roll.add_argument("--agents", type=int, default=9, help="robots in the world")
    roll.add_argument("--scenario", default="open", help="registered name or GeoJSON file")
    roll.add_argument(
        "--policy",
        choices=["path", "zero"],
        default="path",
        help="path: follow the path tangent; zero: wild motion alone",
    )
    roll.add_argument("--steps", type=int, default=1000, help="max_cycles of the episode")
    roll.add_argument("--seed", type=int, default=0)
    roll.add_argument("--frame-every", type=int, default=4, help="record every k-th step")
    roll.add_argument("--out", default="runs/rollout", help="output folder")
    roll.set_defaults(func=_rollout)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
