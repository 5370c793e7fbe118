"""Every chart flockzoo saves keeps its labels inside the image, its legends inside their axes
and clear of the data, and its intervals inside the range of what they measure.

Each figure is saved to a temporary folder first (the saved layout is the one checked), on
matplotlib's Agg canvas."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flockzoo.bench.scoring import TaskResult
from flockzoo.evaluation.stats import mean_ci95
from flockzoo.evaluation.table import METRICS, RANGES, SweepTable
from flockzoo.figures import error_bounds, fit_labels, legend_in_headroom
from flockzoo.training.logs import QScale, curve_figures, success_figure

pytest.importorskip("matplotlib")


def _saved(fig: Any, path: Path) -> Any:
    fig.savefig(path)  # at the figure's own dpi, so the extents read below are the saved ones
    assert path.stat().st_size > 0
    return fig.canvas.get_renderer()


def _inside(inner: Any, outer: Any, slack: float = 1.0) -> bool:
    return (
        inner.x0 >= outer.x0 - slack
        and inner.y0 >= outer.y0 - slack
        and inner.x1 <= outer.x1 + slack
        and inner.y1 <= outer.y1 + slack
    )


def _data_points(ax: Any) -> np.ndarray:
    """(k, 2) display coordinates of every line vertex, error bar end and bar top of `ax`."""
    points = [np.empty((0, 2))]
    for line in ax.get_lines():
        xy = np.asarray(line.get_xydata(), dtype=float)
        if len(xy):
            points.append(line.get_transform().transform(xy))
    for collection in ax.collections:
        for segment in getattr(collection, "get_segments", list)():
            points.append(collection.get_transform().transform(np.asarray(segment)))
    for patch in ax.patches:
        box = patch.get_window_extent()
        points.append(np.array([[box.x0, box.y1], [box.x1, box.y1]]))
    joined = np.concatenate(points)
    return joined[np.isfinite(joined).all(axis=1)]


def assert_readable(fig: Any, path: Path, twins: dict[Any, tuple[Any, ...]] | None = None) -> None:
    """Saved to `path`: labels inside the figure, each legend inside its axes and over no data
    point of its axes or of the axes listed as its twins."""
    renderer = _saved(fig, path)
    for ax in fig.axes:
        box = ax.get_window_extent(renderer)
        for label in (ax.xaxis.label, ax.yaxis.label, ax.title):
            if label.get_text():
                extent = label.get_window_extent(renderer)
                assert _inside(extent, fig.bbox), (label.get_text(), extent, fig.bbox)
        legend = ax.get_legend()
        if legend is None:
            continue
        frame = legend.get_window_extent(renderer)
        assert _inside(frame, box), (frame, box)
        for other in (ax, *(twins or {}).get(ax, ())):
            points = _data_points(other)
            covered = (
                (points[:, 0] > frame.x0)
                & (points[:, 0] < frame.x1)
                & (points[:, 1] > frame.y0)
                & (points[:, 1] < frame.y1)
            )
            assert not covered.any(), points[covered]


def rising_rows(epochs: int = 12) -> list[dict[str, float]]:
    """A run whose curves climb corner to corner, so any fixed legend corner would cover them."""
    return [
        {
            "epoch": e,
            "reward": -0.5 + 0.05 * e,
            "q_value": -3.0 + 0.4 * e,
            "eval_success": e / (epochs - 1) if e % 2 == 0 else math.nan,
            "eval_time_to_goal": 40.0 - e if e % 2 == 0 else math.nan,
            "eval_contacts": 0.1 if e % 2 == 0 else math.nan,
            "eval_reward": 1.0 if e % 2 == 0 else math.nan,
        }
        for e in range(epochs)
    ]


@pytest.mark.parametrize("cap", [0.3, 100.0])
def test_the_q_value_plot_keeps_its_long_label_inside_the_saved_figure(tmp_path, cap):
    scale = QScale(gamma=0.99, reward_scale=0.1, reward_offset=-1.0)
    figures = curve_figures(rising_rows(), reward_cap=cap, q_scale=scale)
    for name, fig in figures.items():
        assert_readable(fig, tmp_path / name)
    q_ax = figures["q_value.png"].axes[0]
    assert q_ax.get_ylabel().split() == scale.label.split()  # wrapped, not cut
    assert "(r + 1)" in " ".join(q_ax.get_ylabel().split())  # a negative offset reads as +


def test_the_success_plot_legend_clears_both_axes_curves(tmp_path):
    fig = success_figure(rising_rows())
    ax, right = fig.axes
    assert_readable(fig, tmp_path / "success.png", twins={ax: (right,)})
    assert len(ax.get_legend().get_texts()) == 3  # success, time to goal, best epoch


def test_a_label_whose_words_outgrow_the_axes_is_shrunk_until_it_fits(tmp_path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 1.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], label="a line")
    words = " ".join(f"an_unbreakable_identifier_number_{k}" for k in range(3))
    ax.set_ylabel(words)
    size = ax.yaxis.label.get_fontsize()
    fit_labels(fig)
    legend_in_headroom(ax)
    assert_readable(fig, tmp_path / "long.png")
    assert ax.get_ylabel().split() == words.split()
    assert ax.yaxis.label.get_fontsize() < size


def sweep_table(contacts: list[float]) -> SweepTable:
    """Two policies on two cells; every metric's samples are `contacts` shifted into its range,
    so each cell's t-interval reaches below the smallest sample."""
    rows = []
    for policy in ("boids", "field"):
        for scenario, n in (("corridor", 9), ("bent", 9)):
            row: dict[str, Any] = {"policy": policy, "scenario": scenario, "n_agents": n,
                                   "seeds": len(contacts), "episodes": len(contacts)}  # fmt: skip
            for metric in METRICS:
                low, high = RANGES[metric]
                samples = [min(high, low + c) for c in contacts]
                row[metric], row[f"{metric}_ci95"], _ = mean_ci95(samples)
            rows.append(row)
    return SweepTable(rows)


def test_bar_chart_intervals_stop_at_zero_contacts_and_the_legend_clears_the_bars(tmp_path):
    from flockzoo.evaluation.plots import bar_chart, bar_charts

    contacts = [0.0, 0.0, 0.0, 0.4]
    table = sweep_table(contacts)
    mean, half, _ = mean_ci95(contacts)
    assert mean - half < 0  # the raw interval claims negative contacts
    policies, cells = ["boids", "field"], [("corridor", 9), ("bent", 9)]
    for metric in ("collisions_per_robot_minute", "success_rate", "alignment"):  # 3 ranges
        fig = bar_chart(table, metric, policies, cells)
        assert_readable(fig, tmp_path / f"{metric}.png")
        ax = fig.axes[0]
        from matplotlib.container import ErrorbarContainer

        bars = [c.lines[2][0] for c in ax.containers if isinstance(c, ErrorbarContainer)]
        assert len(bars) == len(policies)
        ends = np.concatenate([b.get_segments() for b in bars])  # (k, 2, 2)
        low, high = RANGES[metric]
        assert ends[:, :, 1].min() >= low
        assert ends[:, :, 1].max() <= high
        if metric == "collisions_per_robot_minute":
            assert ends[:, :, 1].min() == 0.0 and ends[:, :, 1].max() == pytest.approx(mean + half)
    written = bar_charts(table, tmp_path / "plots", metrics=("navigation_time",))
    assert [p.name for p in written] == ["navigation_time.png"] and written[0].stat().st_size


def test_error_bounds_clip_at_the_range_and_keep_the_rest():
    yerr = error_bounds([0.1, 0.5, 0.95, 2.0], [0.3, 0.2, 0.3, math.nan], 0.0, 1.0)
    np.testing.assert_allclose(yerr, [[0.1, 0.2, 0.3, 0.0], [0.3, 0.2, 0.05, 0.0]])


@pytest.fixture
def saved(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Every figure saved while the test runs, for the functions that return only a path."""
    import matplotlib.figure

    figures: list[Any] = []
    original = matplotlib.figure.Figure.savefig

    def keep(fig: Any, *args: Any, **kwargs: Any) -> None:
        figures.append(fig)
        original(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return figures


def test_tuning_best_params_plot_is_readable(tmp_path, saved):
    from flockzoo.evaluation.tuning import Objective, SearchSpace, TuningResult, plot_best_params

    space = SearchSpace()
    candidates = space.sample(6, seed=1)
    cases = [("corridor", 9), ("bent", 9), ("corridor", 25), ("open", 100)]
    costs = np.random.default_rng(0).uniform(30, 60, (len(candidates), len(cases)))
    result = TuningResult(candidates, cases, [c[0] for c in cases], SweepTable([]), costs,
                          Objective(), space)  # fmt: skip
    plot_best_params(result, tmp_path / "best_params.png")
    (fig,) = saved
    assert_readable(fig, tmp_path / "again.png")


def test_bench_scores_plot_is_readable(tmp_path, saved, monkeypatch):
    from flockzoo.bench import report, scoring

    monkeypatch.setattr(scoring, "BOOTSTRAP_REPS", 50)  # the picture, not the statistics
    rng = np.random.default_rng(0)
    keys = ("success", "navigation_time", "time_bound", "contact_events_per_robot_minute")
    record = dict(zip(keys, (1.0, 40.0, 30.0, 0.1), strict=True))
    results = [
        TaskResult(task, [{"score": float(s), **record} for s in rng.uniform(0.55, 0.98, 6)])
        for task in ("open", "corridor", "bent")
    ]
    references = {"boids": {"score": 0.7}, "field": {"score": 0.9}}
    monkeypatch.setattr(report, "stored_reference_scores", lambda task: {})
    rows = [r.summary() for r in results]
    report.plot_scores("mine", results, rows, tmp_path / "scores.png", lambda t: references)
    (fig,) = saved
    assert_readable(fig, tmp_path / "again.png")


@pytest.mark.parametrize("scale", ["linear", "log", "symlog"])
def test_the_legend_headroom_is_measured_in_the_axis_scale(tmp_path, scale):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x = np.arange(1, 20)
    for k in range(4):
        ax.plot(x, x ** (1 + k / 2), marker="o", label=f"power {1 + k / 2:g}")
    ax.set_yscale(scale)
    legend_in_headroom(ax)
    assert_readable(fig, tmp_path / f"{scale}.png")


def test_a_chart_with_no_finite_bar_marks_every_cell_na_inside_its_axes(tmp_path):
    import warnings

    from flockzoo.evaluation.plots import bar_chart

    table = sweep_table([0.0, 0.2])
    for row in table.rows:
        row["navigation_time"] = row["navigation_time_ci95"] = math.nan  # no episode arrived
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a collapsed layout warns
        fig = bar_chart(table, "navigation_time", ["boids", "field"], [("corridor", 9)])
        assert_readable(fig, tmp_path / "navigation_time.png")
    ax = fig.axes[0]
    marks = [t for t in ax.texts if t.get_text() == "n/a"]
    assert len(marks) == 2
    box = ax.get_window_extent()
    assert all(_inside(t.get_window_extent(), box) for t in marks)
    assert ax.get_ylim()[0] == 0.0
