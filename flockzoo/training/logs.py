"""Per-epoch training records: the CSV, the paper's two plots, optional TensorBoard.

One row per epoch (:data:`COLUMNS`). The plots mirror the paper's Figure 4 (mean episode
reward per epoch, with the reward cap drawn) and Figure 5 (mean Q-value per epoch).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

COLUMNS = (
    "epoch",
    "agents",
    "reward",
    "q_value",
    "critic_loss",
    "actor_loss",
    "alignment",
    "polarization",
    "collisions",
    "success_rate",
    "episodes",
    "updates",
    "frames",
    "wall_time",
)
"""``reward``: mean team reward per step (unscaled); ``q_value``: mean critic estimate over the
epoch's updates; ``collisions``: robots in contact per robot-step; ``success_rate``: share of
the epoch's finished episodes that reached the goal; ``wall_time``: seconds since the run began
(including earlier sessions of a resumed run)."""


def read_rows(path: Path) -> list[dict[str, float]]:
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]


def write_rows(path: Path, rows: Sequence[dict[str, float]]) -> None:
    """Rewrite the CSV (small: one row per epoch), keeping it consistent after a resume."""
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(COLUMNS))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row[k] for k in COLUMNS})
    tmp.replace(path)


def plot_curves(
    rows: Sequence[dict[str, float]], out: Path, reward_cap: float | None
) -> list[Path]:
    """Write ``reward.png`` and ``q_value.png``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [int(r["epoch"]) for r in rows]
    written = []
    for key, label, name in (
        ("reward", "mean reward per step", "reward.png"),
        ("q_value", "mean Q-value", "q_value.png"),
    ):
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
        ax.plot(epochs, [r[key] for r in rows], marker="o", markersize=3)
        if key == "reward" and reward_cap is not None:
            ax.axhline(reward_cap, color="grey", linestyle="--", linewidth=1, label="reward cap")
            ax.legend(loc="lower right")
        ax.set_xlabel("epoch")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / name
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


class TensorBoardLog:
    """Scalars per epoch to TensorBoard; raises with an install hint if it is missing."""

    def __init__(self, folder: Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as error:  # pragma: no cover - depends on the environment
            raise ImportError(
                "TensorBoard logging needs the tensorboard package: pip install tensorboard"
            ) from error
        self.writer = SummaryWriter(str(folder))

    def log(self, row: dict[str, float]) -> None:
        step = int(row["epoch"])
        for key in COLUMNS[1:]:
            value = row[key]
            if not math.isnan(value):
                self.writer.add_scalar(f"train/{key}", value, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
