"""Random actions through the PettingZoo ``ParallelEnv``, with the flock metrics from ``infos``.

What it shows: the plain PettingZoo loop over ``flockzoo.parallel_env`` (a dict of actions
in, five dicts out, ``env.agents`` empty once the episode ends), and where the per-step flock
metrics live: every agent's ``info`` holds the same flock-level values
(``flockzoo.batched.INFO_KEYS``: alignment, polarization, cohesion, collisions, ...).
Random actions are the floor any learned or scripted policy must beat.

Run it::

    python examples/random_rollout.py                        # 9 robots, one 1,000-step episode
    python examples/random_rollout.py --render --out runs/examples    # + random_rollout.gif
    python examples/random_rollout.py --tiny --render --out /tmp/ex   # 60 steps, seconds

The last line printed is the episode summary as ``key=value`` pairs.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import flockzoo

SHOWN = ("alignment", "polarization", "cohesion", "min_distance", "robot_collisions")
"""Info keys printed every ``--print-every`` steps (all of INFO_KEYS are averaged at the end)."""

CUMULATIVE = ("progress", "distance_travelled", "goal_reached", "time")
"""Info keys that accumulate over the episode: the summary reports their final value."""


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=9, help="robots in the world")
    parser.add_argument("--scenario", default="open", help="registered name or GeoJSON file")
    parser.add_argument("--steps", type=int, default=None, help="max_cycles (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="env reset seed and action seed")
    parser.add_argument("--print-every", type=int, default=None, help="steps between rows")
    parser.add_argument("--render", action="store_true", help="write random_rollout.gif")
    parser.add_argument("--tiny", action="store_true", help="60 steps: a seconds-long smoke run")
    parser.add_argument("--out", default="runs/examples", help="folder for the GIF")
    args = parser.parse_args(argv)
    args.steps = args.steps or (60 if args.tiny else 1000)
    args.print_every = args.print_every or (10 if args.tiny else 100)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    env = flockzoo.parallel_env(
        n_agents=args.agents,
        scenario=args.scenario,
        max_cycles=args.steps,
        render_mode="rgb_array" if args.render else None,
    )
    observations, _ = env.reset(seed=args.seed)
    # Seed the action spaces too, so the whole rollout is reproducible from --seed.
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(args.seed + i)
    first = env.possible_agents[0]
    print(f"{args.agents} robots on {args.scenario!r}: observation {observations[first].shape}")
    print(f"{'step':>5} {'reward':>8} " + " ".join(f"{k:>16}" for k in SHOWN))

    frames = [env.render()] if args.render else []
    history: list[dict[str, float]] = []
    step = 0
    while env.agents:  # PettingZoo empties env.agents when every robot is done
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        _, rewards, terminations, _, infos = env.step(actions)
        step += 1
        info = infos[first]  # the flock metrics: the same in every agent's info
        history.append({"reward": float(np.mean(list(rewards.values()))), **info})
        if args.render:
            frames.append(env.render())
        if step % args.print_every == 0 or not env.agents:
            row = history[-1]
            print(f"{step:5d} {row['reward']:8.2f} " + " ".join(f"{row[k]:16.3f}" for k in SHOWN))
    env.close()

    means = {
        f"mean_{key}": float(np.mean([row[key] for row in history]))
        for key in history[0]
        if key not in CUMULATIVE
    }
    final = {f"final_{key}": history[-1][key] for key in CUMULATIVE}
    reached = bool(terminations[first])
    print(f"episode: {step} steps, goal reached: {reached} (random actions rarely get there)")
    if args.render:
        from flockzoo.render import save_gif

        gif = save_gif(
            frames, Path(args.out) / "random_rollout.gif", fps=env.metadata["render_fps"]
        )
        print(f"wrote {gif} ({len(frames)} frames)")
    summary = {"steps": step, **means, **final}
    print(" ".join(f"{k}={v:.4g}" for k, v in summary.items()))
    return 0 if all(math.isfinite(v) for v in summary.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
