"""Per-epoch training records: the CSV, the paper's two plots, optional TensorBoard.

One row per epoch ([`COLUMNS`][flockzoo.training.logs.COLUMNS]). The plots mirror the paper's Figure
4 (mean episode reward per epoch, with the reward cap drawn) and Figure 5 (mean Q-value per epoch);
`success.png` shows the deterministic evaluations (success and time to goal per epoch, the
best epoch marked; [`flockzoo.training.selection`][flockzoo.training.selection]).
"""

from __future__ import annotations

import csv
import functools
import io
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from flockzoo.figures import fit_labels, legend_in_headroom
from flockzoo.training.checkpoint import atomic_write
from flockzoo.training.config import TrainConfig

if TYPE_CHECKING:
    from matplotlib.figure import Figure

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
    "train_success",
    "episodes",
    "updates",
    "frames",
    "wall_time",
    "eval_success",
    "eval_time_to_goal",
    "eval_contacts",
    "eval_reward",
)
"""`reward`: mean team reward per step (unscaled); `q_value`: mean critic estimate over the
epoch's updates, in the critic's units ([`QScale`][flockzoo.training.logs.QScale]); `collisions`:
robots in contact per robot-step; `train_success`: share of the epoch's finished *training* episodes
(exploration noise on, the run's `max_cycles`) that ended at the goal, out of `episodes` (episodes
still running when the epoch ends are not counted; `flockzoo evaluate` measures the policy
itself, without noise, on fresh seeds); `wall_time`: seconds since the run began (including
earlier sessions of a resumed run); `eval_success`, `eval_time_to_goal` [s],
`eval_contacts` (per robot-minute), `eval_reward`: the deterministic evaluation after the
epoch on held-out episodes
([`flockzoo.training.selection.EVAL_COLUMNS`][flockzoo.training.selection.EVAL_COLUMNS]), NaN in
epochs without one."""


@dataclass(frozen=True)
class QScale:
    """What the critic's Q estimates: the discounted return of the *scaled* reward the
    replay buffer holds, sum_t gamma^t (r_t - reward_offset) * reward_scale (the loss's TD(0)
    target is r' + gamma Q'). A reward held at r forever has Q = (r - offset) * scale /
    (1 - gamma)."""

    gamma: float
    reward_scale: float
    reward_offset: float = 0.0

    def steady(self, reward: float) -> float:
        """Q of a reward `reward` (unscaled, per step) held forever."""
        return (reward - self.reward_offset) * self.reward_scale / (1.0 - self.gamma)

    @property
    def label(self) -> str:
        sign = "-" if self.reward_offset > 0 else "+"
        offset = f" {sign} {abs(self.reward_offset):g}" if self.reward_offset else ""
        return (
            f"mean Q: discounted return of (r{offset}) x {self.reward_scale:g}, "
            f"gamma {self.gamma:g}\n(Q = {self.steady(self.reward_offset + 1.0):g} per unit of "
            "reward held forever)"
        )


def read_rows(path: Path) -> list[dict[str, float]]:
    """A run's metrics.csv as rows of floats (what `write_rows` wrote; no file: no rows)."""
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]


def rows_csv(rows: Sequence[dict[str, float]]) -> bytes:
    """The CSV file [`write_rows`][flockzoo.training.logs.write_rows] writes for `rows`."""
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(COLUMNS))
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row.get(k, math.nan) for k in COLUMNS})
    return text.getvalue().encode()


def write_rows(path: Path, rows: Sequence[dict[str, float]]) -> None:
    """Rewrite the CSV (small: one row per epoch), keeping it consistent after a resume."""
    data = rows_csv(rows)
    atomic_write(path, lambda handle: handle.write(data))


def plot_names(rows: Sequence[dict[str, float]]) -> list[str]:
    """The plot files [`plot_curves`][flockzoo.training.logs.plot_curves] draws for `rows`."""
    from flockzoo.training.selection import evaluated

    return ["reward.png", "q_value.png"] + (["success.png"] if any(map(evaluated, rows)) else [])


def plot_curves(
    rows: Sequence[dict[str, float]],
    out: Path,
    reward_cap: float | None,
    q_scale: QScale | None = None,
) -> list[Path]:
    """Write `reward.png` and `q_value.png`
    ([`curve_figures`][flockzoo.training.logs.curve_figures]), and `success.png` once an epoch was
    evaluated ([`success_figure`][flockzoo.training.logs.success_figure]); returns their paths."""
    written = []
    figures = curve_figures(rows, reward_cap, q_scale)
    success = success_figure(rows)
    if success is not None:
        figures["success.png"] = success
    for name, fig in figures.items():
        path = Path(out) / name
        atomic_write(path, functools.partial(fig.savefig, format="png"))
        written.append(path)
    return written


def curve_figures(
    rows: Sequence[dict[str, float]], reward_cap: float | None, q_scale: QScale | None = None
) -> dict[str, Figure]:
    """The reward and Q-value curves per epoch, as figures keyed by file name.

    Whole-number epoch ticks, y axes fitted to the data; the reward cap (and the Q of a reward
    held at the cap, with `q_scale`) is drawn when it is near the data, else named in the
    legend as off scale. Labels fit the figure and the legend sits above the data
    ([`flockzoo.figures`][flockzoo.figures]). Bare Agg figures: pyplot's backend is left alone.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    epochs = [int(r["epoch"]) for r in rows]
    q_cap = q_scale.steady(reward_cap) if q_scale is not None and reward_cap is not None else None
    figures = {}
    for key, label, name, reference, ref_label in (
        ("reward", "mean team reward per step", "reward.png", reward_cap, "reward cap"),
        (
            "q_value",
            q_scale.label if q_scale is not None else "mean Q-value",
            "q_value.png",
            q_cap,
            "Q of the reward cap held forever",
        ),
    ):
        fig = Figure(figsize=(6, 3.8), dpi=110, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        values = [r[key] for r in rows]
        ax.plot(epochs, values, marker="o", markersize=3)
        finite = [v for v in values if math.isfinite(v)]
        if finite:
            low, high = _fitted(finite, reference)
            ax.set_ylim(low, high)
            if reference is not None:
                if low <= reference <= high:
                    ax.axhline(reference, color="grey", linestyle="--", linewidth=1,
                               label=f"{ref_label} ({reference:g})")  # fmt: skip
                else:
                    where = "above" if reference > high else "below"
                    ax.plot([], [], " ", label=f"{ref_label}: {reference:g} (off scale, {where})")
        else:
            ax.text(0.5, 0.5, "no gradient updates yet", ha="center", transform=ax.transAxes)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if epochs:
            ax.set_xlim(min(epochs) - 0.5, max(epochs) + 0.5)
        ax.set_xlabel("epoch")
        ax.set_ylabel(label, fontsize="small" if "\n" in label else "medium")
        ax.grid(alpha=0.3)
        fit_labels(fig)
        if ax.get_legend_handles_labels()[0]:
            legend_in_headroom(ax)
        figures[name] = fig
    return figures


def success_figure(rows: Sequence[dict[str, float]]) -> Figure | None:
    """Evaluation success (left axis) and mean time to goal (right axis) per evaluated epoch,
    the best epoch marked; None when no epoch was evaluated."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    from flockzoo.training.selection import best_row, evaluated

    done = [r for r in rows if evaluated(r)]
    if not done:
        return None
    epochs = [int(r["epoch"]) for r in done]
    fig = Figure(figsize=(6, 3.8), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.plot(epochs, [r["eval_success"] for r in done], marker="o", markersize=3,
            color="tab:blue", label="success")  # fmt: skip
    ax.set_ylim(-0.05, 1.05)
    ax.set_yticks([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])  # the headroom above 1 holds the legend
    ax.set_ylabel("evaluation success (no exploration noise)", fontsize="small")
    ax.set_xlabel("epoch")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlim(min(epochs) - 0.5, max(epochs) + 0.5)
    ax.grid(alpha=0.3)
    times = [r.get("eval_time_to_goal", math.nan) for r in done]
    right = ax.twinx()
    right.plot(epochs, times, marker="s", markersize=3, linestyle="--", color="tab:orange",
               label="time to goal")  # fmt: skip
    right.set_ylabel("mean time to goal of successful episodes [s]", fontsize="small")
    finite = [t for t in times if math.isfinite(t)]
    if finite:
        low, high = _fitted(finite, None)
        right.set_ylim(max(0.0, low), high)
    else:
        right.set_yticks([])
        right.text(0.5, 0.5, "no episode reached the goal yet", ha="center",
                   transform=right.transAxes)  # fmt: skip
    best = best_row(done)
    handles = ax.get_lines() + right.get_lines()
    if best is not None:
        handles.append(ax.axvline(int(best["epoch"]), color="grey", linestyle=":", linewidth=1,
                                  label=f"best (epoch {int(best['epoch'])})"))  # fmt: skip
    fit_labels(fig)
    legend_in_headroom(ax, handles, twins=(right,))
    return fig


def _fitted(values: Sequence[float], reference: float | None) -> tuple[float, float]:
    """y limits around `values`, widened to `reference` when it lies within a quarter of
    the data's span (or within 10% of its magnitude) of them."""
    low, high = min(values), max(values)
    span = high - low or max(abs(high) * 0.1, 1e-3)
    reach = max(0.25 * span, 0.1 * max(abs(low), abs(high)))
    if reference is not None and low - reach <= reference <= high + reach:
        low, high = min(low, reference), max(high, reference)
        span = high - low or span
    pad = 0.08 * span
    return low - pad, high + pad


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
            value = row.get(key, math.nan)
            if not math.isnan(value):
                self.writer.add_scalar(f"train/{key}", value, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


PLOT_INTERVAL_S = 30.0
"""Seconds of wall time between two redraws of a run's plots (and at the session's end).
Drawing a figure, with the two layout passes that fit the labels and place the legend
([`flockzoo.figures`][flockzoo.figures]), and the first drawing's import of matplotlib are
slow next to an epoch of a short run, so redrawing after every epoch was a visible share of it
(docs/performance.md). `metrics.csv` is rewritten after every epoch, whatever the
interval."""


class RunLog:
    """Where a training session reports: `metrics.csv`, the plots, TensorBoard, the progress
    bar and the caller's `on_epoch` callback.

    The loop's *log* step: [`epoch`][flockzoo.training.logs.RunLog.epoch] after each epoch's
    checkpoint, [`batch`][flockzoo.training.logs.RunLog.batch] after each collected batch,
    [`close`][flockzoo.training.logs.RunLog.close] when the session ends (also on an error or
    Ctrl-C). Nothing here draws random numbers, so logging never changes what a run trains.

    Args:
        run: the run folder.
        config: the run's config (`tensorboard`, `progress`, the Q scale, the budget).
        reward_cap: the env's per-step reward cap, drawn on `reward.png`.
        start_epoch: the first epoch of this session (a resumed run's bar starts there).
        batches_per_epoch: progress bar steps per epoch.
        on_epoch: called with each epoch's row plus `best_epoch`.

    Raises:
        ImportError: `config.tensorboard` without the tensorboard package.
    """

    def __init__(
        self,
        run: Path,
        config: TrainConfig,
        reward_cap: float,
        *,
        start_epoch: int,
        batches_per_epoch: int,
        on_epoch: Callable[[dict[str, float]], None] | None = None,
    ) -> None:
        self.run, self.reward_cap, self.on_epoch = run, reward_cap, on_epoch
        self._unplotted: Sequence[dict[str, float]] | None = None
        self._plotted_at = time.monotonic()  # the first drawing waits an interval too
        self.q_scale = QScale(config.gamma, config.reward_scale, config.reward_offset)
        self.tensorboard = TensorBoardLog(run / "tensorboard") if config.tensorboard else None
        self.bar = None
        if config.progress:
            from tqdm import tqdm

            self.bar = tqdm(
                total=config.epochs * batches_per_epoch,
                initial=start_epoch * batches_per_epoch,
                desc="ddpg",
                unit="batch",
            )

    def batch(self) -> None:
        """One batch collected (and its updates made): advance the progress bar."""
        if self.bar is not None:
            self.bar.update(1)

    def epoch(self, rows: Sequence[dict[str, float]], best_epoch: float) -> None:
        """The run's rows after an epoch (its row last): rewrite the CSV, and the plots when
        [`PLOT_INTERVAL_S`][flockzoo.training.logs.PLOT_INTERVAL_S] have passed since they were
        last drawn (`close` draws the rest), show the row on the bar and in TensorBoard, then
        call `on_epoch`.

        Args:
            rows: every epoch's row so far, the checkpoint's copy (the CSV mirrors it).
            best_epoch: the run's best evaluated epoch so far (NaN before the first
                evaluation), passed on to `on_epoch`.
        """
        row = rows[-1]
        write_rows(self.run / "metrics.csv", rows)
        self._unplotted = list(rows)
        if time.monotonic() - self._plotted_at >= PLOT_INTERVAL_S:
            self._plot()
        if self.bar is not None:
            self.bar.set_postfix(reward=f"{row['reward']:.1f}", q=f"{row['q_value']:.2f}",
                                 eval_success=f"{row['eval_success']:.2f}")  # fmt: skip
        if self.tensorboard is not None:
            self.tensorboard.log(row)
        if self.on_epoch is not None:
            self.on_epoch({**row, "best_epoch": best_epoch})

    def _plot(self) -> None:
        """Draw the plots of the rows not drawn yet."""
        if self._unplotted is not None:
            plot_curves(self._unplotted, self.run, self.reward_cap, q_scale=self.q_scale)
            self._unplotted = None
        self._plotted_at = time.monotonic()

    def close(self) -> None:
        """Draw the plots up to the last epoch, close the bar and the TensorBoard writer."""
        self._plot()
        if self.bar is not None:
            self.bar.close()
        if self.tensorboard is not None:
            self.tensorboard.close()
