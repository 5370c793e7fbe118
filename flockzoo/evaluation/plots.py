"""Figures of a sweep: bar charts per metric, trajectory images, one GIF per policy.

matplotlib and Pillow are imported only when a figure is drawn, and bar charts draw on a bare
`matplotlib.figure.Figure` with the Agg canvas, so nothing here touches pyplot's global
backend (a sweep can run headless, or inside a session that has a GUI window open).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from flockzoo.batched import BatchedFlock
from flockzoo.evaluation.table import AXIS_LABELS, METRICS, RANGES, SweepTable
from flockzoo.figures import error_bounds, fit_labels, legend_in_headroom
from flockzoo.policy import Policy

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def bar_charts(
    table: SweepTable, out_dir: str | os.PathLike[str], metrics: Sequence[str] = METRICS
) -> list[Path]:
    """One PNG per metric: cells (scenario, n) on x, one bar per policy, 95% CI error bars.

    Bars whose mean is NaN (e.g. navigation time with no success) are marked "n/a"; NaN
    error bars (one seed) are drawn as none; error bars stop at the metric's range
    ([`RANGES`][flockzoo.evaluation.table.RANGES]: no contacts below zero). The policies'
    legend sits inside the axes, above the bars.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policies = list(dict.fromkeys(r["policy"] for r in table.rows))
    cells = list(dict.fromkeys((r["scenario"], r["n_agents"]) for r in table.rows))
    paths = []
    for metric in metrics:
        fig = bar_chart(table, metric, policies, cells)
        path = out / f"{metric}.png"
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths


def bar_chart(
    table: SweepTable,
    metric: str,
    policies: Sequence[str],
    cells: Sequence[tuple[str, int]],
) -> Figure:
    """The figure of one metric of [`bar_charts`][flockzoo.evaluation.plots.bar_charts]."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    width = 0.8 / max(1, len(policies))
    x = np.arange(len(cells))
    low, high = RANGES.get(metric, (-math.inf, math.inf))
    wide = max(6.0, 0.4 * len(cells) * max(1, len(policies)) + 2.0)
    fig = Figure(figsize=(wide, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for j, policy in enumerate(policies):
        mean = np.full(len(cells), np.nan)
        half = np.full(len(cells), np.nan)
        for i, (scenario, n) in enumerate(cells):
            try:
                row = table.cell(policy, scenario, n)
            except KeyError:
                continue
            mean[i] = row[metric]
            half[i] = row[f"{metric}_ci95"]
        shown = np.isfinite(mean)
        offset = (j - (len(policies) - 1) / 2) * width
        color = f"C{j % 10}"  # fixed per policy, so the legend holds for empty bars too
        ax.bar(
            x[shown] + offset,
            mean[shown],
            width,
            yerr=error_bounds(mean[shown], half[shown], low, high),
            capsize=2,
            color=color,
        )
        for xi in x[~shown] + offset:  # NaN: say so instead of leaving a silent gap
            ax.text(xi, 0, "n/a", ha="center", va="bottom", fontsize=7, color=color,
                    rotation=90)  # fmt: skip
    ax.set_xticks(x, [f"{s}\nn={n}" for s, n in cells])
    ax.set_xlim(-0.5, len(cells) - 0.5)  # without any bar, autoscaling would crop the n/a marks
    if not ax.patches:  # no finite mean: an empty scale from the metric's floor, not around 0
        ax.set_ylim(max(0.0, low), 1.0)
    ax.set_title(metric)
    ax.set_ylabel(AXIS_LABELS.get(metric, metric))
    ax.grid(axis="y", alpha=0.3)
    fit_labels(fig)
    legend_in_headroom(ax, [Patch(color=f"C{j % 10}", label=p) for j, p in enumerate(policies)])
    return fig


@dataclass
class Episode:
    """One recorded episode of world 0: poses (T + 1, n, 3) [x, y, theta], reset included."""

    poses: np.ndarray
    success: bool

    @property
    def steps(self) -> int:
        return self.poses.shape[0] - 1


@torch.no_grad()
def record_episode(core: BatchedFlock, policy: Policy, seed: int) -> Episode:
    """Run world 0 of `core` (num_envs 1) from `reset(seed)` to its end, keeping poses."""
    if core.num_envs != 1:
        raise ValueError(f"record_episode needs a core with num_envs=1, got {core.num_envs}")
    obs = core.reset(seed=seed)
    poses = [core.world.poses[0].double().cpu().numpy().copy()]
    while True:
        result = core.step(policy(obs, core.state()))
        obs = result.obs
        poses.append(core.world.poses[0].double().cpu().numpy().copy())
        if bool(result.terminated[0]) or bool(result.truncated[0]):
            return Episode(np.stack(poses), bool(result.terminated[0]))


def trajectory_image(core: BatchedFlock, episode: Episode, size: int = 600) -> np.ndarray:
    """The final poses on the scenario with every robot's path as a trail, (H, W, 3) uint8."""
    from flockzoo.render import render_frame

    return render_frame(
        core.scenario,
        episode.poses[-1],
        core.config.robot_radius,
        trail=episode.poses[:, :, :2],
        size=size,
    )


def episode_frames(
    core: BatchedFlock, episode: Episode, every: int = 5, size: int = 400, trail: int = 50
) -> list[np.ndarray]:
    """Frames every `every` steps (and the last), each with the last `trail` positions, the
    clock, a scale bar and the legend."""
    from flockzoo.render import render_frame

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    times = list(range(0, episode.steps + 1, every))
    if times[-1] != episode.steps:
        times.append(episode.steps)
    return [
        render_frame(
            core.scenario,
            episode.poses[t],
            core.config.robot_radius,
            trail=episode.poses[max(0, t - trail) : t + 1, :, :2],
            size=size,
            legend=True,
            clock=t * core.config.dt,
        )
        for t in times
    ]


def save_png(image: np.ndarray, path: str | os.PathLike[str]) -> Path:
    """Write an (H, W, 3) uint8 image as PNG with Pillow."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)
    return path
