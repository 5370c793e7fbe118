"""Frames, windows and videos of one flockzoo world.

`render_frame` draws a scenario and its robots into an RGB `uint8` array with PIL's
`ImageDraw` (about a millisecond per frame at n = 100, fast enough to record every step);
it backs `render_mode="rgb_array"`. [`HumanViewer`][flockzoo.render.HumanViewer] shows such frames
in a matplotlib window for `render_mode="human"`. [`save_gif`][flockzoo.render.save_gif] and
[`save_mp4`][flockzoo.render.save_mp4] write episodes.

What a frame shows (world y axis up, as in the world):

* grey: outside the arena and its holes; white: the arena; dark grey: obstacles;
* a thin grey outline: the spawn region; a blue polyline: the navigation path;
  a translucent green disc: the goal region;
* robots as discs coloured by heading on the hue circle (0 rad = red, pi/2 = yellow-green,
  pi = cyan, 3 pi/2 = violet), so an aligned flock is one colour, with a dark heading tick
  from the centre to the rim; optional LiDAR beams as thin red lines and optional trails;
* with `legend=True` or a `clock`, a key strip below the map: the simulation clock
  (`t = 12.3 s`), a scale bar of [`scale_bar_length`][flockzoo.render.scale_bar_length]
  metres and what each marker means (GIFs of `flockzoo render` carry it on every frame).

Pillow and matplotlib are optional (`pip install "flockzoo[render]"`) and imported only
inside the functions that need them, so `import flockzoo.render` works headless.

The scenario is used by duck typing: any object with `arena` (shapely Polygon),
`obstacles` (sequence of Polygons), `path` (LineString), `spawn_region` (Polygon),
`goal_radius` (float), `goal` (array `(2,)`) and `bounds` (minx, miny, maxx, maxy).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from flockzoo._extras import install_command

if TYPE_CHECKING:
    from PIL import ImageDraw

__all__ = [
    "MARGIN",
    "HumanViewer",
    "RenderableScenario",
    "heading_colors",
    "render_frame",
    "save_gif",
    "save_mp4",
    "scale_bar_length",
]


_NON_INTERACTIVE_BACKENDS = frozenset({"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"})
"""matplotlib's built-in backends that draw no window (`agg` is its fallback without a
display)."""

MARGIN = 0.03
"""Blank border around the scenario bounds, as a fraction of their longest side."""

_OUTSIDE = (170, 170, 170)
_FREE = (255, 255, 255)
_OBSTACLE = (60, 60, 64)
_PATH = (40, 90, 200)
_SPAWN = (120, 120, 120)
_GOAL_FILL = (40, 180, 80, 70)
_GOAL_EDGE = (30, 140, 60)
_BEAM = (230, 60, 60, 110)
_TICK = (20, 20, 20)
_MIN_ROBOT_PX = 2.0
_KEY_BACK = (250, 250, 250)
_KEY_INK = (25, 25, 25)


class RenderableScenario(Protocol):
    """What [`render_frame`][flockzoo.render.render_frame] reads from a scenario
    (`flockzoo.geometry.Scenario` fits)."""

    @property
    def arena(self) -> Any: ...  # shapely Polygon
    @property
    def obstacles(self) -> Sequence[Any]: ...  # shapely Polygons
    @property
    def path(self) -> Any: ...  # shapely LineString
    @property
    def spawn_region(self) -> Any: ...  # shapely Polygon
    @property
    def goal_radius(self) -> float: ...
    @property
    def goal(self) -> np.ndarray: ...  # (2,)
    @property
    def bounds(self) -> tuple[float, float, float, float]: ...


def _require_pil() -> tuple[Any, Any]:
    """Import Pillow's `Image` and `ImageDraw` or fail with the install hint."""
    try:
        from PIL import Image, ImageDraw
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(f"flockzoo rendering needs Pillow: {install_command('render')}") from err
    return Image, ImageDraw


class _Viewport:
    """World [m] to pixel transform: uniform scale, y axis flipped so world y points up."""

    def __init__(self, bounds: tuple[float, float, float, float], size: int) -> None:
        minx, miny, maxx, maxy = (float(v) for v in bounds)
        span = max(maxx - minx, maxy - miny)
        if not math.isfinite(span) or span <= 0:
            raise ValueError(f"scenario bounds must have a positive extent, got {bounds}")
        pad = MARGIN * span
        self.x0 = minx - pad
        self.y1 = maxy + pad
        self.scale = size / (span + 2 * pad)  # pixels per metre
        self.width = max(1, round((maxx - minx + 2 * pad) * self.scale))
        self.height = max(1, round((maxy - miny + 2 * pad) * self.scale))

    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """`(..., 2)` world points -> `(..., 2)` float pixel coordinates (column, row)."""
        xy = np.asarray(xy, dtype=np.float64)
        col = (xy[..., 0] - self.x0) * self.scale
        row = (self.y1 - xy[..., 1]) * self.scale
        return np.stack([col, row], axis=-1)


def heading_colors(theta: np.ndarray) -> np.ndarray:
    """Robot colours by heading: hue = theta / (2 pi) on the HSV circle.

    Args:
        theta: `(n,)` headings [rad].

    Returns:
        `(n, 3)` `uint8` RGB colours.
    """
    h = np.mod(np.asarray(theta, dtype=np.float64), 2 * np.pi) / (2 * np.pi) * 6.0  # (n,)
    s, v = 0.85, 0.92
    i = np.floor(h).astype(np.int64) % 6
    f = h - np.floor(h)
    p = np.full_like(h, v * (1 - s))
    q = v * (1 - s * f)
    t = v * (1 - s * (1 - f))
    vv = np.full_like(h, v)
    table = np.stack(
        [
            np.stack([vv, t, p], -1),
            np.stack([q, vv, p], -1),
            np.stack([p, vv, t], -1),
            np.stack([p, q, vv], -1),
            np.stack([t, p, vv], -1),
            np.stack([vv, p, q], -1),
        ]
    )  # (6, n, 3)
    rgb = table[i, np.arange(h.shape[0])]  # (n, 3)
    return np.round(rgb * 255).astype(np.uint8)


def _rings(geom: Any) -> Iterable[tuple[np.ndarray, list[np.ndarray]]]:
    """(exterior, holes) coordinate arrays of each polygon in `geom` (Polygon or Multi)."""
    if geom is None or geom.is_empty:
        return
    for poly in getattr(geom, "geoms", (geom,)):
        if poly.geom_type != "Polygon":
            continue
        holes = [np.asarray(r.coords) for r in poly.interiors]
        yield np.asarray(poly.exterior.coords), holes


def _lines(geom: Any) -> Iterable[np.ndarray]:
    """Coordinate arrays of each line in `geom` (LineString or MultiLineString)."""
    if geom is None or geom.is_empty:
        return
    for line in getattr(geom, "geoms", (geom,)):
        yield np.asarray(line.coords)


def _flat(px: np.ndarray) -> list[float]:
    """`(k, 2)` pixel coordinates -> the flat `[x0, y0, x1, y1, ...]` list PIL wants."""
    return px.reshape(-1).tolist()


def _draw_scenario(
    draw: ImageDraw.ImageDraw, scenario: RenderableScenario, view: _Viewport, lw: int
) -> None:
    for ext, holes in _rings(scenario.arena):
        draw.polygon(_flat(view.to_pixel(ext)), fill=_FREE)
        for hole in holes:
            draw.polygon(_flat(view.to_pixel(hole)), fill=_OUTSIDE)
    for obstacle in scenario.obstacles:
        for ext, holes in _rings(obstacle):
            draw.polygon(_flat(view.to_pixel(ext)), fill=_OBSTACLE)
            for hole in holes:
                draw.polygon(_flat(view.to_pixel(hole)), fill=_FREE)
    for ext, _ in _rings(scenario.spawn_region):
        draw.line(_flat(view.to_pixel(ext)), fill=_SPAWN, width=max(1, lw // 2))
    for coords in _lines(scenario.path):
        draw.line(_flat(view.to_pixel(coords)), fill=_PATH, width=lw, joint="curve")
    gx, gy = view.to_pixel(np.asarray(scenario.goal, dtype=np.float64)[:2])
    gr = float(scenario.goal_radius) * view.scale
    draw.ellipse(
        (gx - gr, gy - gr, gx + gr, gy + gr), fill=_GOAL_FILL, outline=_GOAL_EDGE, width=lw
    )


FIELD_ARROWS = 28
"""Arrows of the field overlay along the image's longest side."""
_FIELD = (90, 110, 160, 150)  # translucent blue-grey


def _draw_field(
    draw: ImageDraw.ImageDraw, field: Any, bounds: Sequence[float], view: _Viewport, lw: int
) -> None:
    """phi as short arrows (a line and a dot at the head) on a grid, where the field's raster
    cell is free space."""
    minx, miny, maxx, maxy = (float(v) for v in bounds)
    step = max(maxx - minx, maxy - miny) / FIELD_ARROWS
    xs = np.arange(minx + step / 2, maxx, step)
    ys = np.arange(miny + step / 2, maxy, step)
    points = np.stack(np.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)  # (P, 2)
    ox, oy = field.origin
    h, w = field.free.shape
    col = np.clip(np.rint((points[:, 0] - ox) / field.cell).astype(int), 0, w - 1)
    row = np.clip(np.rint((points[:, 1] - oy) / field.cell).astype(int), 0, h - 1)
    points = points[field.free[row, col]]
    if not len(points):
        return
    heads = points + 0.4 * step * field.direction_at(points)  # (P, 2)
    tails_px, heads_px = view.to_pixel(points), view.to_pixel(heads)
    dot = max(1.0, lw * 0.8)
    for (x0, y0), (x1, y1) in zip(tails_px, heads_px, strict=True):
        draw.line((x0, y0, x1, y1), fill=_FIELD, width=max(1, lw // 2))
        draw.ellipse((x1 - dot, y1 - dot, x1 + dot, y1 + dot), fill=_FIELD)


def render_frame(
    scenario: RenderableScenario,
    poses: np.ndarray,
    robot_radius: float,
    *,
    lidar: np.ndarray | None = None,
    size: int = 600,
    trail: np.ndarray | None = None,
    field: Any = None,
    legend: bool = False,
    clock: float | None = None,
) -> np.ndarray:
    """Draw one world: arena, obstacles, path, spawn and goal regions, robots.

    Args:
        scenario: the world's geometry (see
            [`RenderableScenario`][flockzoo.render.RenderableScenario]).
        poses: `(n, 3)` robot poses `[x, y, theta]` [m, m, rad].
        robot_radius: body radius [m]; robots are drawn at least 2 px in radius.
        lidar: optional `(n, beams)` ranges [m]; beam `k` points at
            `theta + 2 pi k / beams` (beam 0 along the heading, counter-clockwise).
        size: length in pixels of the image's longest side; the other side follows the
            aspect ratio of `scenario.bounds` (plus a [`MARGIN`][flockzoo.render.MARGIN] border).
        trail: optional `(T, n, 2)` past positions [m], drawn as one line per robot.
        field: optional [`NavigationField`][flockzoo.geometry.field.NavigationField] of the
            map (flock_v1): its direction phi drawn as faint arrows on a grid of
            `FIELD_ARROWS` points along the longest side, in free space only.
        legend: add the key strip below the map: a scale bar and what each marker drawn
            means (robots, goal, path, obstacles, spawn region, and the field, beams and
            trails when drawn).
        clock: simulation time [s], written at the key strip's left (`t = 12.3 s`); adds
            the strip (with its scale bar) by itself.

    Returns:
        `(H, W, 3)` `uint8` RGB image; image up is world +y. The map has `max(H, W) == size`;
        a key strip adds rows below it, the map's pixels unchanged.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must have shape (n, 3) [x, y, theta], got {poses.shape}")
    n = poses.shape[0]
    if not isinstance(size, (int, np.integer)) or size < 8:
        raise ValueError(f"size must be an int >= 8 pixels, got {size!r}")
    if lidar is not None:
        lidar = np.asarray(lidar, dtype=np.float64)
        if lidar.ndim != 2 or lidar.shape[0] != n or lidar.shape[1] < 1:
            raise ValueError(f"lidar must have shape (n={n}, beams), got {lidar.shape}")
    if trail is not None:
        trail = np.asarray(trail, dtype=np.float64)
        if trail.ndim != 3 or trail.shape[1:] != (n, 2):
            raise ValueError(f"trail must have shape (T, n={n}, 2), got {trail.shape}")

    Image, ImageDraw = _require_pil()
    view = _Viewport(scenario.bounds, int(size))
    lw = max(1, round(view.width / 300 if view.width > view.height else view.height / 300))
    img = Image.new("RGB", (view.width, view.height), _OUTSIDE)
    draw = ImageDraw.Draw(img, "RGBA")  # RGBA drawing blends translucent fills into RGB
    _draw_scenario(draw, scenario, view, lw)
    if field is not None:
        _draw_field(draw, field, scenario.bounds, view, lw)

    if n > 0:
        _draw_robots(draw, poses, robot_radius, view, lw, lidar, trail)
    if not legend and clock is None:
        return np.asarray(img)
    items = _legend_items(field is not None, lidar is not None, trail is not None) if legend else []
    return np.asarray(_with_key(img, view, scenario.bounds, items, clock))


def _draw_robots(
    draw: ImageDraw.ImageDraw,
    poses: np.ndarray,
    robot_radius: float,
    view: _Viewport,
    lw: int,
    lidar: np.ndarray | None,
    trail: np.ndarray | None,
) -> None:
    """Trails, beams, then the robots' discs and heading ticks (`poses` `(n, 3)`, n >= 1)."""
    n = poses.shape[0]
    xy = poses[:, :2]  # (n, 2)
    theta = poses[:, 2]  # (n,)
    colors = heading_colors(theta)  # (n, 3)
    centre = view.to_pixel(xy)  # (n, 2)

    if trail is not None and trail.shape[0] >= 2:
        tpx = view.to_pixel(trail)  # (T, n, 2)
        faded = (0.5 * colors + 0.5 * 255).astype(np.uint8)  # (n, 3)
        for i in range(n):
            draw.line(_flat(tpx[:, i]), fill=tuple(faded[i].tolist()), width=max(1, lw // 2))

    if lidar is not None:
        beams = lidar.shape[1]
        angles = theta[:, None] + 2 * np.pi * np.arange(beams) / beams  # (n, beams)
        ends = xy[:, None, :] + lidar[..., None] * np.stack(
            [np.cos(angles), np.sin(angles)], axis=-1
        )  # (n, beams, 2)
        epx = view.to_pixel(ends)  # (n, beams, 2)
        # One polyline per robot, centre -> end 0 -> centre -> end 1 ..., a star of beams:
        # the same pixels as n * beams separate lines at a fraction of the calls.
        star = np.empty((n, 2 * beams + 1, 2))
        star[:, 0::2] = centre[:, None, :]
        star[:, 1::2] = epx
        for i in range(n):
            draw.line(_flat(star[i]), fill=_BEAM, width=1)

    r = max(_MIN_ROBOT_PX, float(robot_radius) * view.scale)
    tips = centre + r * np.stack([np.cos(theta), -np.sin(theta)], axis=-1)  # (n, 2), y down
    tick_w = max(1, round(r / 4))
    for (cx, cy), (tx, ty), c in zip(centre.tolist(), tips.tolist(), colors.tolist(), strict=True):
        draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=tuple(c), outline=_TICK)
        draw.line((cx, cy, tx, ty), fill=_TICK, width=tick_w)


SCALE_BAR_LENGTHS = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0)
"""Lengths [m] a scale bar may have: round numbers a reader takes in at a glance."""


def scale_bar_length(width: float) -> float:
    """The scale bar's length [m] for a map `width` metres wide: the longest of
    `SCALE_BAR_LENGTHS` at most a fifth of it (long enough to measure by, short enough to
    leave the strip room for the legend), the shortest for a tiny map."""
    fitting = [length for length in SCALE_BAR_LENGTHS if length <= width / 5]
    return fitting[-1] if fitting else SCALE_BAR_LENGTHS[0]


_LEGEND = {
    "robot": "robot (colour = heading)",
    "goal": "goal",
    "path": "path",
    "obstacle": "obstacle / wall",
    "outside": "outside arena",
    "spawn": "spawn region",
    "field": "field direction",
    "beam": "LiDAR beam",
    "trail": "trail",
}
"""Marker -> its legend text, in the order the legend lists them."""


def _legend_items(field: bool, lidar: bool, trail: bool) -> list[str]:
    """The markers a frame shows: always the scene's, the optional layers when drawn."""
    shown = {"field": field, "beam": lidar, "trail": trail}
    return [name for name in _LEGEND if shown.get(name, True)]


def _font(pixels: int) -> Any:
    """Pillow's bundled font at `pixels` (its fixed bitmap font without FreeType)."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=pixels)
    except (TypeError, ValueError, OSError, ImportError):  # pragma: no cover - old or bare Pillow
        return ImageFont.load_default()


def _with_key(
    img: Any,
    view: _Viewport,
    bounds: Sequence[float],
    items: Sequence[str],
    clock: float | None,
) -> Any:
    """`img` with the key strip added below: clock, scale bar, then the legend `items`, laid
    out left to right and wrapped onto more rows as the width requires."""
    Image, ImageDraw = _require_pil()
    width = img.width
    text_px = max(9, round(max(view.width, view.height) / 50))
    font = _font(text_px)
    pad, gap, mark = text_px // 2, text_px, text_px  # mark: a symbol's side [px]
    row_h = round(1.6 * text_px)
    length = scale_bar_length(float(bounds[2]) - float(bounds[0]))
    bar_px = max(1, round(length * view.scale))
    blocks: list[tuple[str, str, float]] = []  # (kind, text, width in px)
    if clock is not None:
        # room for clocks up to 9999.9 s, so the layout stays put as the clock ticks
        widest = f"t = {'8' * max(6, len(f'{clock:.1f}'))} s"
        blocks.append(("clock", f"t = {clock:.1f} s", font.getlength(widest)))
    scale_text = f"{length:g} m"
    blocks.append(("scale", scale_text, bar_px + pad + font.getlength(scale_text)))
    for name in items:
        blocks.append((name, _LEGEND[name], mark + pad + font.getlength(_LEGEND[name])))
    placed: list[tuple[str, str, float, int]] = []
    x: float = pad
    row = 0
    for kind, text, w in blocks:
        if x > pad and x + w > width - pad:
            x, row = pad, row + 1
        placed.append((kind, text, x, row))
        x += w + gap
    strip = Image.new("RGB", (width, img.height + (row + 1) * row_h + pad), _KEY_BACK)
    strip.paste(img, (0, 0))
    draw = ImageDraw.Draw(strip, "RGBA")
    for kind, text, x, row in placed:
        mid = img.height + pad // 2 + row * row_h + row_h / 2  # the row's centre line
        if kind == "clock":
            draw.text((x, mid), text, fill=_KEY_INK, font=font, anchor="lm")
            continue
        if kind == "scale":
            _draw_scale_bar(draw, x, mid, bar_px, max(2, text_px // 3))
            draw.text((x + bar_px + pad, mid), text, fill=_KEY_INK, font=font, anchor="lm")
            continue
        _draw_mark(draw, kind, (x, mid - mark / 2, x + mark, mid + mark / 2))
        draw.text((x + mark + pad, mid), text, fill=_KEY_INK, font=font, anchor="lm")
    return strip


def _draw_scale_bar(
    draw: ImageDraw.ImageDraw, x: float, mid: float, length: int, tick: int
) -> None:
    """A bar `length` pixels long from `x` on the line `mid`, with end ticks."""
    draw.line((x, mid, x + length, mid), fill=_KEY_INK, width=max(2, tick // 2))
    for end in (x, x + length):
        draw.line((end, mid - tick, end, mid + tick), fill=_KEY_INK, width=1)


def _draw_mark(
    draw: ImageDraw.ImageDraw, kind: str, box: tuple[float, float, float, float]
) -> None:
    """The legend's symbol of marker `kind` in the square `box`, drawn as the map draws it."""
    x0, y0, x1, y1 = box
    cy = (y0 + y1) / 2
    if kind == "robot":
        draw.ellipse(box, fill=tuple(heading_colors(np.zeros(1))[0].tolist()), outline=_TICK)
        draw.line(((x0 + x1) / 2, cy, x1, cy), fill=_TICK, width=max(1, round((x1 - x0) / 8)))
    elif kind == "goal":
        draw.ellipse(box, fill=_GOAL_FILL, outline=_GOAL_EDGE, width=2)
    elif kind == "path":
        draw.line((x0, cy, x1, cy), fill=_PATH, width=3)
    elif kind == "obstacle":
        draw.rectangle(box, fill=_OBSTACLE)
    elif kind == "outside":
        draw.rectangle(box, fill=_OUTSIDE)
    elif kind == "spawn":
        draw.rectangle(box, outline=_SPAWN, width=1)
    elif kind == "field":
        draw.line((x0, cy, x1 - 2, cy), fill=_FIELD, width=2)
        draw.ellipse((x1 - 4, cy - 2, x1, cy + 2), fill=_FIELD)
    elif kind == "beam":
        draw.line((x0, y1, x1, y0), fill=_BEAM, width=1)
    elif kind == "trail":
        draw.line((x0, y1, (x0 + x1) / 2, cy, x1, cy), fill=(200, 150, 150), width=2)


class HumanViewer:
    """A matplotlib window showing frames as they come (`render_mode="human"`).

    The first [`show`][flockzoo.render.HumanViewer.show] opens the window (interactive mode) and
    creates one image artist; later calls only swap its pixels, so showing a frame costs a redraw,
    not a new plot. Closing the window by hand is fine: the next
    [`show`][flockzoo.render.HumanViewer.show] opens a new one.

    Without a display matplotlib falls back to a non-interactive backend (`agg`) and no
    window can appear; the first [`show`][flockzoo.render.HumanViewer.show] then warns once
    (`UserWarning`) and points to `render_mode="rgb_array"`, which returns the frames instead.
    """

    def __init__(self, title: str = "flockzoo", pause: float = 1e-3) -> None:
        """
        Args:
            title: window title.
            pause: seconds given to the GUI event loop after each frame.
        """
        self.title = title
        self.pause = pause
        self._plt: Any = None
        self._fig: Any = None
        self._image: Any = None
        self._warned_headless = False

    def _open(self, frame: np.ndarray) -> None:
        try:
            import matplotlib.pyplot as plt
        except ImportError as err:  # pragma: no cover - depends on the environment
            raise ImportError(
                f"the human viewer needs matplotlib: {install_command('render')}"
            ) from err
        self._plt = plt
        backend = plt.get_backend()
        if backend.lower() in _NON_INTERACTIVE_BACKENDS and not self._warned_headless:
            self._warned_headless = True
            warnings.warn(
                f"render_mode='human' shows nothing: matplotlib uses the non-interactive "
                f"backend {backend!r} (no display found). To get frames, create the env with "
                "render_mode='rgb_array' (render() returns them; flockzoo.render.save_gif "
                "writes a GIF), or run where a display is available.",
                UserWarning,
                stacklevel=4,
            )
        plt.ion()
        height, width = frame.shape[:2]
        dpi = 100
        self._fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        if self._fig.canvas.manager is not None:
            self._fig.canvas.manager.set_window_title(self.title)
        ax = self._fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        self._image = ax.imshow(frame, interpolation="nearest")
        self._fig.show()

    @property
    def is_open(self) -> bool:
        """Whether the window exists (it may have been closed by the user)."""
        return self._fig is not None and self._plt.fignum_exists(self._fig.number)

    def show(self, frame: np.ndarray) -> None:
        """Display an `(H, W, 3)` `uint8` frame, reusing the window and image artist."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"frame must have shape (H, W, 3), got {frame.shape}")
        if not self.is_open:
            self._open(frame)
        elif self._image.get_array().shape != frame.shape:
            height, width = frame.shape[:2]
            self._image.set_extent((-0.5, width - 0.5, height - 0.5, -0.5))
            self._image.axes.set_xlim(-0.5, width - 0.5)
            self._image.axes.set_ylim(height - 0.5, -0.5)
            self._image.set_data(frame)
        else:
            self._image.set_data(frame)
        self._fig.canvas.draw_idle()
        self._fig.canvas.flush_events()
        if self.pause > 0 and self._plt.get_backend().lower() != "agg":
            self._plt.pause(self.pause)

    def close(self) -> None:
        """Close the window; safe to call more than once."""
        if self._fig is not None:
            self._plt.close(self._fig)
        self._fig = None
        self._image = None

    def __enter__(self) -> HumanViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _check_frames(frames: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Validate a non-empty sequence of equal-shape `(H, W, 3)` `uint8` frames."""
    out = [np.asarray(f) for f in frames]
    if not out:
        raise ValueError("no frames to save")
    shape = out[0].shape
    for k, f in enumerate(out):
        if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
            raise ValueError(f"frame {k} must be an (H, W, 3) uint8 array, got {f.shape} {f.dtype}")
        if f.shape != shape:
            raise ValueError(f"frame {k} has shape {f.shape}, frame 0 has {shape}")
    return out


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write frames as a looping, palette-optimised GIF with Pillow.

    Pillow merges consecutive identical frames into one longer frame, so the file can hold
    fewer frames than given while playing for the same total time.

    Args:
        frames: `(H, W, 3)` `uint8` frames, all the same shape (e.g. from
            [`render_frame`][flockzoo.render.render_frame]).
        path: output file; parent folders are created.
        fps: frames per second (GIF delays are whole hundredths of a second).

    Returns:
        The path written.
    """
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    arrays = _check_frames(frames)
    Image, _ = _require_pil()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in arrays]
    images[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=max(10, round(1000 / fps)),
        loop=0,
        optimize=True,
    )
    return path


VIDEO_SUFFIXES = (".gif", ".mp4")
"""Video formats [`save_video`][flockzoo.render.save_video] writes, by file suffix."""


def check_video_path(path: str | Path) -> Path:
    """`path` as a video file flockzoo can write, checked before anything is simulated: its
    is not a folder, its suffix names a format of `VIDEO_SUFFIXES` (an `x.png` would otherwise
    get GIF data), the format's writer is installed (MP4 needs imageio-ffmpeg), and its
    folder is a folder this process may write in (or one it may create).

    Raises:
        ValueError: another suffix, a folder, or a folder that cannot be written.
        ImportError: `.mp4` without imageio and imageio-ffmpeg (with the install command).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"--out {path} is a folder; give a file such as {path / 'episode.gif'}")
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(
            f"--out {path}: a video file ending in {' or '.join(VIDEO_SUFFIXES)} "
            f"(got {path.suffix or 'no suffix'!r})"
        )
    if path.suffix.lower() == ".mp4":
        _require_ffmpeg()
    parent = next((p for p in (path.parent, *path.parent.parents) if p.exists()), Path("."))
    if not parent.is_dir():
        raise ValueError(f"--out {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {path}: the folder {parent} is not writable by this user")
    return path


def save_video(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """[`save_mp4`][flockzoo.render.save_mp4] for a `.mp4` path, else
    [`save_gif`][flockzoo.render.save_gif], after
    [`check_video_path`][flockzoo.render.check_video_path]."""
    path = check_video_path(path)
    save = save_mp4 if path.suffix.lower() == ".mp4" else save_gif
    return save(frames, path, fps=fps)


def _require_ffmpeg() -> Any:
    """`imageio.v2`, with its ffmpeg backend, or an ImportError with the render extra's
    install command."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the backend imageio needs for MP4)
    except ImportError as err:
        raise ImportError(
            f"saving MP4 needs imageio with ffmpeg (the 'render' extra): "
            f"{install_command('render')} (or write a .gif)"
        ) from err
    return imageio


def save_mp4(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write frames as an H.264 MP4 through imageio's ffmpeg plugin.

    Frames with an odd width or height are padded by one white pixel (H.264 with yuv420p
    needs even sizes).

    Args:
        frames: `(H, W, 3)` `uint8` frames, all the same shape.
        path: output file; parent folders are created.
        fps: frames per second.

    Returns:
        The path written.

    Raises:
        ImportError: imageio or its ffmpeg backend is not installed.
    """
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    arrays = _check_frames(frames)
    imageio = _require_ffmpeg()
    height, width = arrays[0].shape[:2]
    pad = ((0, height % 2), (0, width % 2), (0, 0))
    odd = height % 2 == 1 or width % 2 == 1
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, format="FFMPEG", fps=fps, macro_block_size=1) as writer:
        for f in arrays:
            writer.append_data(np.pad(f, pad, constant_values=255) if odd else f)
    return path
