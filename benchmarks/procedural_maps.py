"""A picture of a dozen ``procedural`` maps, for docs/scenarios.md.

    python benchmarks/procedural_maps.py --agents 25 --out docs/img/procedural_maps.png

Each panel is ``flockzoo.scenarios.make("procedural", n, seed)`` drawn by
``flockzoo.render.render_frame`` with robots at their spawn poses (coloured by heading), the
path in blue and the goal disc in green; the title gives the seed, the kind and the path length.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from flockzoo import scenarios
from flockzoo.render import render_frame
from flockzoo.scenarios import procedural

RADIUS = 0.105


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agents", type=int, default=25, help="population the maps are sized to")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(12)), help="12 seeds")
    parser.add_argument("--out", type=Path, default=Path("docs/img/procedural_maps.png"))
    args = parser.parse_args()
    if len(args.seeds) != 12:
        parser.error(f"--seeds takes 12 seeds (a 3 x 4 grid), got {len(args.seeds)}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 4, figsize=(16, 11.5))
    for ax, seed in zip(axes.flat, args.seeds, strict=True):
        scenario = scenarios.make("procedural", args.agents, seed, RADIUS)
        poses = scenarios.spawn_poses(scenario, args.agents, RADIUS, np.random.default_rng(seed))
        ax.imshow(render_frame(scenario, poses, RADIUS, size=520))
        minx, miny, maxx, maxy = scenario.bounds
        ax.set_title(
            f"seed {seed}: {procedural.kind_of(seed)}\n"
            f"{maxx - minx:.1f} x {maxy - miny:.1f} m, path {scenario.path.length:.1f} m",
            fontsize=11,
        )
        ax.set_axis_off()
    fig.suptitle(
        f'scenario="procedural", n_agents={args.agents}, scenario_seed in {args.seeds} '
        "(each panel scaled to fit)",
        fontsize=13,
    )
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
