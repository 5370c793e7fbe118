"""The layout rules every flockzoo chart follows, in one place.

* every axis label lies inside the saved figure: constrained layout makes room beside the axes,
  but a rotated y label longer than its axes' height spills over the top and bottom edges
  whatever the layout does, so [`fit_labels`][flockzoo.figures.fit_labels] wraps (and at
  last shrinks) such labels until they fit;
* legends sit inside their axes without covering data:
  [`legend_in_headroom`][flockzoo.figures.legend_in_headroom] puts the legend across the top
  and raises the y limits so the data stay below it (`loc="best"` still covers points when the
  data fill the axes, and a legend outside the axes costs the plot its width);
* an interval never claims impossible values:
  [`error_bounds`][flockzoo.figures.error_bounds] clips a symmetric half-width at the range
  of the quantity (no contacts below zero, no success rate above one).

matplotlib is not imported here: the functions take the caller's figure and axes (bare
`Figure` objects on the Agg canvas, so pyplot's global backend is left alone).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.legend import Legend
    from matplotlib.text import Text

__all__ = ["HEADROOM_LIMIT", "error_bounds", "fit_labels", "legend_in_headroom"]

HEADROOM_LIMIT = 0.45
"""Largest share of an axes' height a legend may take at its top; a legend that needs more
goes where matplotlib's `loc="best"` finds the least overlap instead."""

_MIN_WRAP = 12  # characters per line: narrower wrapping stops helping and starts to look broken
_MIN_FONT_PT = 5.0


def error_bounds(
    mean: Sequence[float] | np.ndarray,
    half: Sequence[float] | np.ndarray,
    low: float = -math.inf,
    high: float = math.inf,
) -> np.ndarray:
    """`yerr` of a symmetric interval `mean +- half` clipped to the quantity's range.

    Args:
        mean: `(k,)` central values.
        half: `(k,)` half-widths (NaN: no interval, drawn as none).
        low: smallest possible value (0 for counts, rates and times).
        high: largest possible value (1 for a success rate).

    Returns:
        `(2, k)` non-negative distances below and above `mean`, the form matplotlib's `yerr`
        takes, with `mean - below >= low` and `mean + above <= high`.
    """
    m = np.asarray(mean, dtype=np.float64)
    h = np.nan_to_num(np.asarray(half, dtype=np.float64), nan=0.0)  # (k,)
    below = np.clip(np.minimum(h, m - low), 0.0, None)
    above = np.clip(np.minimum(h, high - m), 0.0, None)
    return np.stack([below, above])  # (2, k)


def fit_labels(fig: Figure) -> None:
    """Wrap, then shrink, every axis label of `fig` that is longer than its axes' side.

    Lines already in a label are kept as paragraphs; each is wrapped at word boundaries into
    2, 3, ... lines of similar length until the label fits, and only a label still too long
    with lines of `_MIN_WRAP` characters gets a smaller font. Run it
    after everything is drawn on the axes and before saving (it lays the figure out once).
    """
    _lay_out(fig)
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    for ax in fig.axes:
        box = ax.get_window_extent(renderer)
        _fit(ax.xaxis.label, box.width, renderer, vertical=False)
        _fit(ax.yaxis.label, box.height, renderer, vertical=True)


def _lay_out(fig: Figure) -> None:
    """Place the axes as saving will (the layout engine alone: no artist is drawn)."""
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.execute(fig)


def _fit(text: Text, room: float, renderer: Any, vertical: bool) -> None:
    """Rewrap `text` until its length along its reading direction is at most `room` pixels."""

    def length() -> float:
        extent = text.get_window_extent(renderer)
        return float(extent.height if vertical else extent.width)

    original = text.get_text()
    if not original or length() <= room:
        return
    paragraphs = original.split("\n")
    for lines in range(2, max(map(len, paragraphs)) // _MIN_WRAP + 1):
        text.set_text("\n".join(_balanced(p, lines) for p in paragraphs))
        if length() <= room:
            return
    points = text.get_fontproperties().get_size_in_points()
    while length() > room and points > _MIN_FONT_PT:
        points = max(_MIN_FONT_PT, 0.9 * points)
        text.set_fontsize(points)


def _balanced(paragraph: str, lines: int) -> str:
    """`paragraph` wrapped at word boundaries into at most `lines` lines of similar length
    (the narrowest wrapping that needs no more), so no lone word is left on a last line."""
    for width in range(math.ceil(len(paragraph) / lines), len(paragraph) + 1):
        wrapped = textwrap.wrap(paragraph, width, break_long_words=False, break_on_hyphens=False)
        if len(wrapped) <= lines:
            return "\n".join(wrapped)
    return paragraph


def legend_in_headroom(
    ax: Axes,
    handles: Sequence[Any] | None = None,
    *,
    twins: Sequence[Axes] = (),
    fontsize: str | float = "small",
) -> Legend:
    """A legend across the top of `ax`, in room made for it above the data.

    The legend takes as many columns as fit the axes' width; the y limits of `ax` and of its
    `twins` (axes sharing its pixels, such as a `twinx`) are raised by the legend's height,
    so everything drawn within the old limits stays below the legend. Call it last, after the
    limits are final (and after [`fit_labels`][flockzoo.figures.fit_labels]). The room is
    measured in the axis' own scale, so log and symlog axes get it too.

    Args:
        ax: the axes that holds the legend.
        handles: artists to list (default: every labelled artist of `ax`).
        twins: further axes over the same area whose data must stay clear too.
        fontsize: the legend's font size.

    Returns:
        The legend.
    """
    fig = ax.get_figure(root=True)
    assert fig is not None, "the axes must belong to a figure"
    if handles is None:
        handles = ax.get_legend_handles_labels()[0]
    handles = list(handles)
    _lay_out(fig)
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    box = ax.get_window_extent(renderer)
    for ncol in range(max(1, len(handles)), 0, -1):
        legend = ax.legend(handles=handles, loc="upper left", ncol=ncol, fontsize=fontsize)
        extent = legend.get_window_extent(renderer)
        if extent.x1 <= box.x1 or ncol == 1:
            break
    share = (box.y1 - extent.y0 + 0.5 * legend.borderaxespad * legend.prop.get_size_in_points()
             * fig.dpi / 72) / box.height  # fmt: skip
    if extent.x1 > box.x1 or share > HEADROOM_LIMIT:
        return ax.legend(handles=handles, loc="best", fontsize=fontsize)
    for axes in (ax, *twins):
        scale = axes.yaxis.get_transform()  # data -> the axis' linear space (log, symlog)
        bottom, top = scale.transform(np.array(axes.get_ylim()))
        raised = scale.inverted().transform(np.array([bottom + (top - bottom) / (1.0 - share)]))
        axes.set_ylim(axes.get_ylim()[0], float(raised[0]))
    return legend
