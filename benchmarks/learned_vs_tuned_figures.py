"""Figures and compact tables for the "Learned vs hand-tuned flocking" section of
docs/results.md, from finished ``flockzoo sweep`` / ``flockzoo tune`` folders.

    python benchmarks/learned_vs_tuned_figures.py \
        --sweeps runs/generalization runs/generalization_custom \
        --tuning docs/runs/tuning --checkpoint pretrained:paper_n9 --out docs/img

Writes ``tuning_regret.png`` (every searched boids setting's extra cost over the best of
each case), ``generalization_success.png`` (one panel per policy: scenarios x population sizes,
colour = success rate, text = success and time to goal), ``learned_vs_boids_trajectories.png``
(the learned policy and default boids side by side on a few cells, first seed) and prints
markdown: the merged generalization table (success, time to goal, contacts, alignment, closest
pair, each mean ± 95 % CI over seeds) and the tuning comparison in the same compact form.
Why a separate script: the sweep and tune commands write one folder each; the results page
needs them side by side, and small enough to commit.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from flockzoo.evaluation import SweepTable
from flockzoo.figures import fit_labels, legend_in_headroom
from flockzoo.specs import parse_case

COLUMNS = (
    ("success_rate", "success", "{:.2f}"),
    ("navigation_time", "time to goal [s]", "{:.1f}"),
    ("collisions_per_robot_minute", "contacts / robot / min", "{:.2f}"),
    ("alignment", "alignment", "{:.3f}"),
    ("min_distance", "closest pair [m]", "{:.3f}"),
)


def cell_text(row: dict, metric: str, fmt: str) -> str:
    mean, half = row[metric], row[f"{metric}_ci95"]
    if not math.isfinite(mean):
        return "—"
    return fmt.format(mean) + (f" ± {fmt.format(half)}" if math.isfinite(half) else "")


def compact_markdown(rows: list[dict], columns=COLUMNS, extra: tuple = ()) -> str:
    """A markdown table of the chosen metrics, mean ± CI, one row per cell."""
    cols = (*columns, *extra)
    head = ["policy", "scenario", "n", *(label for _, label, _ in cols)]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---:|" + "---:|" * len(cols)]
    for row in rows:
        cells = [row["policy"], row["scenario"], str(row["n_agents"])]
        cells += [cell_text(row, m, f) for m, _, f in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def success_heatmap(rows: list[dict], path: Path) -> Path:
    """Panels per policy; rows scenarios, columns n; colour success rate, text time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    policies = list(dict.fromkeys(r["policy"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    sizes = sorted({r["n_agents"] for r in rows})
    index = {(r["policy"], r["scenario"], r["n_agents"]): r for r in rows}
    fig = Figure(figsize=(3.2 * len(policies) + 0.8, 0.45 * len(scenarios) + 1.4),
                 layout="constrained")  # fmt: skip
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(policies), sharey=True, squeeze=False)[0]
    image = None
    for ax, policy in zip(axes, policies, strict=True):
        grid = np.full((len(scenarios), len(sizes)), np.nan)
        for i, s in enumerate(scenarios):
            for j, n in enumerate(sizes):
                row = index.get((policy, s, n))
                if row is None:
                    ax.text(j, i, "n/a", ha="center", va="center", fontsize=7, color="0.4")
                    continue
                grid[i, j] = row["success_rate"]
                time = row["navigation_time"]
                label = f"{row['success_rate']:.2f}\n" + (f"{time:.0f} s" if math.isfinite(time)
                                                          else "—")  # fmt: skip
                ax.text(j, i, label, ha="center", va="center", fontsize=7)
        image = ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
        ax.set_xticks(range(len(sizes)), [f"n={n}" for n in sizes], fontsize=8)
        ax.set_yticks(range(len(scenarios)), scenarios, fontsize=8)
        ax.set_title(policy, fontsize=9)
    fig.colorbar(image, ax=list(axes), label="success rate", shrink=0.8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path


def regret_strip(search: SweepTable, path: Path) -> Path:
    """Every candidate's extra cost over the best of its case (symlog y): a flat floor of
    near-ties with a few cliffs is what the search found; defaults and best overall marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cases = list(dict.fromkeys((r["scenario"], r["n_agents"]) for r in search.rows))
    labels = list(dict.fromkeys(r["policy"] for r in search.rows))
    cost = {(r["policy"], r["scenario"], r["n_agents"]): r["cost"] for r in search.rows}
    matrix = np.array([[cost[(p, *c)] for c in cases] for p in labels])
    regret = matrix - matrix.min(axis=0, keepdims=True)
    overall = int(np.argmin(matrix.mean(axis=1)))
    fig = Figure(figsize=(7.5, 3.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x = np.arange(len(cases))
    rng = np.random.default_rng(0)
    for i in range(len(labels)):
        ax.scatter(x + rng.uniform(-0.25, 0.25, len(cases)), regret[i], s=8, color="0.6")
    ax.plot(x, regret[0], "k--", marker="o", ms=4, lw=1, label=f"defaults ({labels[0]})")
    ax.plot(x, regret[overall], "C3-", marker="s", ms=4, lw=1,
            label=f"best overall ({labels[overall]})")  # fmt: skip
    ax.axhline(1.0, color="C0", lw=0.8, ls=":", label="1 s")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(bottom=0.0)
    ax.set_xticks(x, [f"{s}\nn={n}" for s, n in cases], fontsize=7)
    ax.set_ylabel("cost - best of case [s]")
    ax.set_title(f"{len(labels)} boids settings on every case (search seeds)")
    ax.grid(axis="y", alpha=0.3)
    fit_labels(fig)
    legend_in_headroom(ax, fontsize="x-small")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path


def trajectories(checkpoint: str, cells: list[tuple[str, int]], path: Path) -> Path:
    """Learned (top) and default boids (bottom) trails on each cell, seed 0, one PNG."""
    import torch
    from PIL import Image

    from flockzoo.baselines import make_policy
    from flockzoo.batched import BatchedFlock
    from flockzoo.evaluation.plots import record_episode, trajectory_image
    from flockzoo.training.policy import as_policy, load_actor

    torch.set_num_threads(1)
    learned = as_policy(load_actor(checkpoint)[1])
    tiles = []
    for scenario, n in cells:
        core = BatchedFlock(num_envs=1, n_agents=n, scenario=scenario, max_cycles=1000)
        column = []
        for policy in (learned, make_policy("boids", core.config)):
            image = trajectory_image(core, record_episode(core, policy, 0), size=320)
            column.append(Image.fromarray(image))
        tiles.append(column)
    width = sum(max(c.width for c in col) for col in tiles)
    height = max(sum(c.height for c in col) for col in tiles)
    sheet = Image.new("RGB", (width, height), "white")
    x = 0
    for col in tiles:
        y = 0
        for tile in col:
            sheet.paste(tile, (x, y))
            y += tile.height
        x += max(c.width for c in col)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path, optimize=True)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sweeps", nargs="+", type=Path, required=True, help="sweep folders")
    parser.add_argument("--tuning", type=Path, default=None, help="flockzoo tune folder")
    parser.add_argument("--checkpoint", default=None, help="for the trajectories")
    parser.add_argument(
        "--cells", nargs="+", type=parse_case,
        default=[("corridor", 9), ("open", 25), ("open", 100)],
        help="SCENARIO:N cells of the trajectory sheet",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    args = parser.parse_args()

    rows = [r for folder in args.sweeps for r in SweepTable.read_csv(folder / "table.csv").rows]
    order = {p: i for i, p in enumerate(dict.fromkeys(r["policy"] for r in rows))}
    rows.sort(key=lambda r: order[r["policy"]])
    print("## generalization\n")
    print(compact_markdown(rows))
    print(f"wrote {success_heatmap(rows, args.out / 'generalization_success.png')}")
    if args.tuning is not None:
        search = SweepTable.read_csv(args.tuning / "search.csv")
        print(f"wrote {regret_strip(search, args.out / 'tuning_regret.png')}")
        table = SweepTable.read_csv(args.tuning / "table.csv")
        cost = (("cost", "cost [s]", "{:.1f}"),)
        print("\n## tuning comparison (held-out seeds)\n")
        print(compact_markdown(table.rows, COLUMNS[:3], cost))
    if args.checkpoint is not None:
        out = trajectories(
            args.checkpoint, args.cells, args.out / "learned_vs_boids_trajectories.png"
        )
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
