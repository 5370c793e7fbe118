"""Your own worlds: a scenario built from shapely objects in code, and one loaded from GeoJSON.

What it shows:

1. building a :class:`flockzoo.geometry.Scenario` from shapely geometry (an arena with a
   dividing wall and a door, a pillar, a path through the door, a spawn box) and validating
   it for the population with ``scenarios.make(scenario, n_agents)``;
2. that validation catches impossible worlds when they are built, not hundreds of steps into
   training (a path through the pillar is a ``ValueError`` that says where);
3. writing the code-built world as GeoJSON (``shapely.geometry.mapping``, the format of
   ``docs/scenarios.md``) and loading it back, and loading the committed
   ``examples/scenarios/custom.geojson``;
4. running boids episodes on each with ``flockzoo.evaluation.evaluate_on`` and drawing one
   episode's trails to a PNG. Any scenario goes wherever a name does:
   ``flockzoo.parallel_env(scenario=...)``, ``FlockingEnv``, ``flockzoo train --scenario``.

Run it::

    python examples/custom_scenario.py --out runs/examples          # 9 robots, 4 episodes each
    python examples/custom_scenario.py --tiny --out /tmp/ex         # 1 episode each: seconds

Writes ``room.geojson``, ``room.png`` and ``custom.png`` into ``--out``; the last lines printed
are one ``key=value`` summary per scenario.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from shapely.geometry import LineString, Point, box, mapping
from shapely.ops import unary_union

from flockzoo import scenarios
from flockzoo.baselines import make_policy
from flockzoo.batched import BatchedFlock
from flockzoo.evaluation import evaluate_on
from flockzoo.evaluation.plots import record_episode, save_png, trajectory_image
from flockzoo.geometry import Scenario

CUSTOM_GEOJSON = Path(__file__).resolve().parent / "scenarios" / "custom.geojson"


def build_room(path: LineString | None = None) -> Scenario:
    """A 12 x 6 m hall split by a wall with a 2 m door, a pillar past the door, a path through.

    The wall is a hole-free obstacle touching both long walls, so the door is the only way
    through: robots must squeeze into a gap about the flock's width.
    """
    wall = unary_union([box(5.9, 0.0, 6.1, 2.0), box(5.9, 4.0, 6.1, 6.0)])
    return Scenario(
        name="room",
        arena=box(0.0, 0.0, 12.0, 6.0),
        obstacles=(*wall.geoms, Point(8.5, 4.2).buffer(0.5)),
        path=path or LineString([(1.5, 3.0), (6.0, 3.0), (8.5, 2.4), (10.8, 3.0)]),
        spawn_region=box(0.5, 2.0, 2.5, 4.0),
        goal_radius=1.0,
    )


def write_geojson(scenario: Scenario, path: Path) -> Path:
    """Save ``scenario`` in flockzoo's GeoJSON format (one feature per role)."""

    def feature(role: str, geometry) -> dict:
        return {"type": "Feature", "properties": {"role": role}, "geometry": mapping(geometry)}

    features = [feature("arena", scenario.arena), feature("path", scenario.path)]
    features += [feature("obstacle", o) for o in scenario.obstacles]
    features.append(feature("spawn", scenario.spawn_region))
    collection = {
        "type": "FeatureCollection",
        "properties": {"name": scenario.name, "goal_radius": scenario.goal_radius},
        "features": features,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(collection, indent=1))
    return path


def run(scenario: Scenario, args: argparse.Namespace, out: Path) -> dict[str, float]:
    """Boids episodes on ``scenario``: summary of the records, and a PNG of the first one."""
    core = BatchedFlock(
        num_envs=1, n_agents=args.agents, scenario=scenario, max_cycles=args.max_cycles
    )
    policy = make_policy("boids", core.config)
    episode = record_episode(core, policy, seed=args.seed)
    png = save_png(trajectory_image(core, episode, size=args.size), out / f"{scenario.name}.png")
    print(f"  trails of one episode: {png}")
    return evaluate_on(core, policy, episodes=args.episodes, seed=args.seed).summary()


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=9, help="robots per world")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per scenario")
    parser.add_argument("--max-cycles", type=int, default=1000, help="steps before truncation")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    parser.add_argument("--size", type=int, default=None, help="PNG size in pixels")
    parser.add_argument("--tiny", action="store_true", help="one episode per scenario: seconds")
    parser.add_argument("--out", default="runs/examples", help="folder for GeoJSON and PNGs")
    args = parser.parse_args(argv)
    args.episodes = args.episodes or (1 if args.tiny else 4)
    args.size = args.size or (300 if args.tiny else 600)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = Path(args.out)

    room = scenarios.make(build_room(), n_agents=args.agents)  # validated for the population
    try:
        build_room(path=LineString([(1.5, 3.0), (8.5, 4.2), (10.8, 3.0)]))  # through the pillar
    except ValueError as error:
        print(f"rejected at construction, as it should be:\n  {error}")
    else:
        print("a path through the pillar was accepted: validation is broken")
        return 1

    saved = write_geojson(room, out / "room.geojson")
    reloaded = scenarios.make(saved, n_agents=args.agents)
    if reloaded.summary() != room.summary():
        print(f"GeoJSON round trip changed the world: {reloaded.summary()}")
        return 1
    custom = scenarios.make(CUSTOM_GEOJSON, n_agents=args.agents)

    summaries = {}
    for scenario in (reloaded, custom):
        print(f"{scenario.name}: {scenario.summary()}")
        summaries[scenario.name] = run(scenario, args, out)
    for name, summary in summaries.items():
        keys = ("success_rate", "navigation_time", "alignment", "collisions_per_robot_minute")
        print(f"scenario={name} " + " ".join(f"{k}={summary[k]:.4g}" for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
