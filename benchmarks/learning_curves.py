"""Learning curves that show flocking, not just reward: docs/results.md's figure.

    python benchmarks/learning_curves.py \
        "default n=9 (10 seeds)=docs/runs/seed_study/seed_*" \
        "default n=100=docs/runs/default_n100_scratch" \
        "paper CNN actor + local critics n=100=docs/runs/paper_local_n100" \
        "paper CNN actor + team critic n=100=docs/runs/paper_cnn_n100_scratch" \
        --out docs/img/learning_curves.png

Each argument is `LABEL=GLOB`: the run folders matching GLOB form one group (one colour; a
thin line per run, a thick line for the group's mean where it has several). Four panels per
epoch, from each run's metrics.csv: the training reward per step (what the paper plots), and
from the deterministic evaluation after the epoch (held-out episodes, no exploration noise)
the success rate, the time to goal and the contacts per robot-minute. A reward curve alone can
rise while the flock stands still (docs/environment.md); the other three panels are the
evidence that it flocks to the goal.
"""

from __future__ import annotations

import argparse
import glob
import math
from pathlib import Path

from flockzoo.figures import fit_labels, legend_in_headroom
from flockzoo.training.logs import read_rows

PANELS = (
    ("reward", "training reward / step"),
    ("eval_success", "evaluation success rate"),
    ("eval_time_to_goal", "evaluation time to goal [s]"),
    ("eval_contacts", "evaluation contacts / robot-min"),
)


def groups(specs: list[str]) -> list[tuple[str, list[list[dict[str, float]]]]]:
    """(label, the rows of each matching run) per `LABEL=GLOB` argument."""
    out = []
    for spec in specs:
        label, sep, pattern = spec.rpartition("=")
        if not sep or not label:
            raise SystemExit(f"{spec!r}: expected LABEL=GLOB")
        runs = sorted(Path(p) for p in glob.glob(pattern) if (Path(p) / "metrics.csv").is_file())
        if not runs:
            raise SystemExit(f"{pattern!r} matches no run folder with a metrics.csv")
        out.append((label, [read_rows(run / "metrics.csv") for run in runs]))
    return out


def series(rows: list[dict[str, float]], key: str) -> tuple[list[float], list[float]]:
    """Epochs and values of one column, epochs without the value left out."""
    points = [(r["epoch"], r.get(key, math.nan)) for r in rows]
    points = [(e, v) for e, v in points if math.isfinite(v)]
    return [e for e, _ in points], [v for _, v in points]


def mean_curve(runs: list[list[dict[str, float]]], key: str) -> tuple[list[float], list[float]]:
    """Mean over the runs at each epoch every run has a value for."""
    by_epoch: dict[float, list[float]] = {}
    for rows in runs:
        for epoch, value in zip(*series(rows, key), strict=True):
            by_epoch.setdefault(epoch, []).append(value)
    epochs = sorted(e for e, v in by_epoch.items() if len(v) == len(runs))
    return epochs, [sum(by_epoch[e]) / len(runs) for e in epochs]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("groups", nargs="+", help="LABEL=GLOB of run folders")
    parser.add_argument("--out", type=Path, default=Path("docs/img/learning_curves.png"))
    args = parser.parse_args(argv)
    data = groups(args.groups)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True, layout="constrained")
    for index, (label, runs) in enumerate(data):
        colour = f"C{index}"
        for key, ax in zip((k for k, _ in PANELS), axes.flat, strict=True):
            for rows in runs:
                epochs, values = series(rows, key)
                style = {"lw": 0.8, "alpha": 0.35} if len(runs) > 1 else {"lw": 1.8}
                ax.plot(epochs, values, color=colour, marker=".", ms=3, **style,
                        label=None if len(runs) > 1 else label)  # fmt: skip
            if len(runs) > 1:
                epochs, values = mean_curve(runs, key)
                ax.plot(epochs, values, color=colour, lw=2.2, label=f"{label} (mean)")
    for (key, title), ax in zip(PANELS, axes.flat, strict=True):
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if key == "eval_success":
            ax.set_ylim(-0.05, 1.05)
    for ax in axes[1]:
        ax.set_xlabel("epoch (1,000 env steps)")
    fig.suptitle("flockzoo DDPG: reward beside success, time to goal and contacts")
    fit_labels(fig)
    legend_in_headroom(axes[0, 0], fontsize=8)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
