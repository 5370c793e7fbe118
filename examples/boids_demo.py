"""The boids baseline flies a flock through the corridor's bend; GIF and navigation time.

What it shows: a scripted controller driving the PettingZoo env with one call per step. Every
flockzoo controller maps stacked observations (n, obs_dim) to actions (n, 2), so the robots'
observations are stacked, one ``boids`` call acts for all of them, and the rows are handed
back as the action dict. Boids sees only each robot's own LiDAR and heading error
(``docs/baselines.md``), as a learned policy would. The frames are drawn with
``flockzoo.render.render_frame`` (with each robot's recent trail) and written with
``flockzoo.render.save_gif``.

Run it::

    python examples/boids_demo.py --out runs/examples       # 9 robots, up to 1,000 steps
    python examples/boids_demo.py --agents 25 --cohesion-weight 0.8 --out runs/examples
    python examples/boids_demo.py --tiny --out /tmp/ex      # small frames: seconds

Boids reaches the goal in about 37 s of simulated time at n = 9 (docs/results.md), within
the tiny budget too, so ``--tiny`` only shrinks and thins the frames. The last line printed is
the summary as ``key=value`` pairs (``navigation_time`` is nan if the flock did not arrive).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import flockzoo
from flockzoo.baselines import make_policy
from flockzoo.render import render_frame, save_gif

TRAIL_STEPS = 60
"""Past positions drawn behind each robot (6 s of flight)."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=9, help="robots in the flock")
    parser.add_argument("--scenario", default="corridor", help="registered name or GeoJSON file")
    parser.add_argument("--max-cycles", type=int, default=1000, help="steps before truncation")
    parser.add_argument("--seed", type=int, default=0, help="reset seed (spawn poses)")
    parser.add_argument("--cohesion-weight", type=float, default=0.5, help="a BoidsParams field")
    parser.add_argument("--frame-every", type=int, default=None, help="steps between GIF frames")
    parser.add_argument("--size", type=int, default=None, help="GIF frame size in pixels")
    parser.add_argument("--tiny", action="store_true", help="small, sparse frames: seconds")
    parser.add_argument("--out", default="runs/examples", help="folder for boids_demo.gif")
    args = parser.parse_args(argv)
    args.frame_every = args.frame_every or (10 if args.tiny else 4)
    args.size = args.size or (240 if args.tiny else 500)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    env = flockzoo.parallel_env(
        n_agents=args.agents, scenario=args.scenario, max_cycles=args.max_cycles
    )
    policy = make_policy("boids", env.config, cohesion_weight=args.cohesion_weight)
    print(f"{policy} on {args.scenario!r} with {args.agents} robots")

    def frame(positions: list[np.ndarray]) -> np.ndarray:
        trail = np.stack(positions[-TRAIL_STEPS:])  # (T, n, 2)
        return render_frame(
            env.scenario, env.poses, env.config.robot_radius, trail=trail, size=args.size
        )

    observations, _ = env.reset(seed=args.seed)
    positions = [env.poses[:, :2]]
    frames = [frame(positions)]
    alignment: list[float] = []
    contacts = 0.0
    while env.agents:
        stacked = np.stack([observations[a] for a in env.agents])  # (n, obs_dim)
        actions = dict(zip(env.agents, policy(stacked), strict=True))  # rows (2,) each
        observations, _, terminations, _, infos = env.step(actions)
        info = next(iter(infos.values()))  # flock metrics, the same for every robot
        alignment.append(info["alignment"])
        contacts += info["robot_collisions"] + info["wall_collisions"]
        positions.append(env.poses[:, :2])
        if len(alignment) % args.frame_every == 0 or not env.agents:
            frames.append(frame(positions))

    reached = bool(next(iter(terminations.values())))
    steps = len(alignment)
    sim_time = info["time"]
    gif = save_gif(frames, Path(args.out) / "boids_demo.gif", fps=10)
    summary = {
        "steps": steps,
        "reached": int(reached),
        "navigation_time": sim_time if reached else math.nan,
        "mean_alignment": float(np.mean(alignment)),
        "final_alignment": alignment[-1],
        "contacts_per_robot_minute": contacts / args.agents / (sim_time / 60.0),
    }
    verdict = f"reached the goal in {sim_time:.1f} s" if reached else "did not reach the goal"
    print(f"boids {verdict} ({steps} steps); mean alignment {summary['mean_alignment']:.3f}")
    print(f"wrote {gif} ({len(frames)} frames)")
    print(" ".join(f"{k}={v:.4g}" for k, v in summary.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
