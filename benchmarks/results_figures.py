"""Figures and a table for docs/results.md from finished training runs.

    python benchmarks/results_figures.py runs/paper_n100 runs/paper_n9 --out docs/img

Writes ``reward_per_epoch.png`` (the paper's Figure 4 for every run, with the 200 cap and
the paper's claim of convergence after about 30 epochs), ``q_value_per_epoch.png`` (its
Figure 5, with the claim that Q rises after about 20 epochs), and prints a markdown table of
each run's wall time and throughput.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from flockzoo.figures import fit_labels, legend_in_headroom


def read(run: Path) -> tuple[dict, list[dict[str, float]]]:
    config = json.loads((run / "config.json").read_text())
    with open(run / "metrics.csv", newline="") as handle:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(handle)]
    return config, rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("runs", nargs="+", type=Path, help="run folders")
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args.out.mkdir(parents=True, exist_ok=True)
    data = [(run, *read(run)) for run in args.runs]
    for key, label, claim, name in (
        ("reward", "mean reward per step", 30, "reward_per_epoch.png"),
        ("q_value", "mean Q-value", 20, "q_value_per_epoch.png"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4), dpi=110, layout="constrained")
        for _run, config, rows in data:
            ax.plot(
                [r["epoch"] for r in rows],
                [r[key] for r in rows],
                marker="o",
                markersize=2.5,
                label=f"n = {config['agents']} ({config['actor']} actor, "
                f"{config.get('critic', 'team')} critic)",
            )
        if key == "reward":
            ax.axhline(200, color="grey", linestyle="--", linewidth=1, label="reward cap 200")
        ax.axvline(
            claim,
            color="tab:red",
            linestyle=":",
            linewidth=1,
            label=f"paper: {'converges' if key == 'reward' else 'rises'} after ~{claim}",
        )
        ax.set_xlabel("epoch (1,000 steps)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        fit_labels(fig)
        legend_in_headroom(ax, fontsize=8)
        fig.savefig(args.out / name)
        plt.close(fig)
        print(f"wrote {args.out / name}")

    print(
        "\n| run | n | epochs | wall time | env steps/s | updates/s | final reward | "
        "best reward | final alignment | success (last 10 epochs) |"
    )
    print("|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|")
    for run, config, rows in data:
        last = rows[-1]
        wall = last["wall_time"]
        tail = rows[-10:]
        success = sum(r.get("train_success", r.get("success_rate", 0.0)) for r in tail) / len(tail)
        print(
            f"| {run.name} | {config['agents']} | {len(rows)} | {wall / 60:.1f} min | "
            f"{last['frames'] / wall:.0f} | {last['updates'] / wall:.0f} | "
            f"{last['reward']:.1f} | {max(r['reward'] for r in rows):.1f} | "
            f"{last['alignment']:.3f} | {success:.2f} |"
        )


if __name__ == "__main__":
    main()
