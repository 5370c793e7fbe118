"""One held-out map of every benchmark task, with its flock at the first scored spawn ->
docs/img/bench_tasks.png.

    python benchmarks/bench_maps.py [--out docs/img/bench_tasks.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from flockzoo.batched import BatchedFlock
from flockzoo.bench import TASKS
from flockzoo.render import render_frame

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "bench_tasks.png")
    args = parser.parse_args()
    columns = 3
    rows = -(-len(TASKS) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4 * columns, 3.3 * rows))
    for ax, task in zip(axes.flat, TASKS.values(), strict=False):
        kwargs = task.env_kwargs()
        map_seed = task.maps[0]
        core = BatchedFlock(num_envs=1, scenario_seed=map_seed or 0, **kwargs)
        core.reset(seed=task.spawn_seed(0, 0))
        image = render_frame(
            core.scenario, core.world.poses[0].double().numpy(), core.config.robot_radius
        )
        ax.imshow(image)
        where = f"map seed {map_seed}" if map_seed is not None else "fixed map"
        ax.set_title(f"{task.name}: n = {task.n_agents}, {where}", fontsize=9)
        ax.axis("off")
    for ax in list(axes.flat)[len(TASKS) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
